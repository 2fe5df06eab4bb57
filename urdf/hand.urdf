<?xml version="1.0"?>
<!-- A human right hand: floating palm (root link `palm`), four fingers and a thumb, 20 joints
     (26 DOF with the floating base), average adult sizes (hand length ~0.185 m; phalanx
     lengths after Buchholz & Armstrong 1992 ratios, rounded), 18 research markers a few mm dorsal
     of the bones (marker_<name> links: 3 on the dorsum, one per phalanx).

     Frames (every link, at q = 0 = the flat hand, fingers straight, adducted and parallel):
       x distal along the bone, z dorsal (the nail / back-of-hand side), y = z x x, which on a
       right hand points radially (towards the thumb). Palm frame origin: the wrist centre (head of
       the capitate); the middle finger's metacarpal lies along +x.
     Fingers (index, middle, ring, little): MCP saddle = `<f>_mcp_abd` about the palm's dorsal
       axis then `<f>_mcp_flex` about the abducted y axis, intersecting at the MCP joint centre;
       `<f>_pip`, `<f>_dip` hinges about y. Flexion is positive about +y (the tip moves palmar, -z).
       Abduction is positive away from the middle finger: about +z for index and middle (middle:
       positive = radial), about -z for ring and little.
     Thumb: frames rotated from the palm by rpy (-1.2, 0.35, 0.6) at the trapeziometacarpal (CMC)
       joint: x along the metacarpal (distal, radial, palmar), z dorsal on the thumb (nail side,
       facing radially). `thumb_cmc_abd` about the thumb's z (positive = palmar abduction, away
       from the palm), `thumb_cmc_flex` about its y, `thumb_mcp`, `thumb_ip` about y; flexion
       positive (the tip moves across the palm, towards the little finger).
     Limits are anatomical active ranges (rad). Lengths in m, angles in rad. -->
<robot name="hand">
  <link name="palm"/>
  <link name="index_saddle"/>
  <link name="index_proximal"/>
  <link name="index_intermediate"/>
  <link name="index_distal"/>
  <link name="middle_saddle"/>
  <link name="middle_proximal"/>
  <link name="middle_intermediate"/>
  <link name="middle_distal"/>
  <link name="ring_saddle"/>
  <link name="ring_proximal"/>
  <link name="ring_intermediate"/>
  <link name="ring_distal"/>
  <link name="little_saddle"/>
  <link name="little_proximal"/>
  <link name="little_intermediate"/>
  <link name="little_distal"/>
  <link name="thumb_saddle"/>
  <link name="thumb_metacarpal"/>
  <link name="thumb_proximal"/>
  <link name="thumb_distal"/>

  <joint name="index_mcp_abd" type="revolute">
    <parent link="palm"/>
    <child link="index_saddle"/>
    <origin xyz="0.08 0.021 -0.002" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.26" upper="0.44" effort="1" velocity="20"/>
  </joint>
  <joint name="index_mcp_flex" type="revolute">
    <parent link="index_saddle"/>
    <child link="index_proximal"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.35" upper="1.57" effort="1" velocity="20"/>
  </joint>
  <joint name="index_pip" type="revolute">
    <parent link="index_proximal"/>
    <child link="index_intermediate"/>
    <origin xyz="0.045 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.10" upper="1.90" effort="1" velocity="20"/>
  </joint>
  <joint name="index_dip" type="revolute">
    <parent link="index_intermediate"/>
    <child link="index_distal"/>
    <origin xyz="0.025 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.20" upper="1.40" effort="1" velocity="20"/>
  </joint>
  <joint name="middle_mcp_abd" type="revolute">
    <parent link="palm"/>
    <child link="middle_saddle"/>
    <origin xyz="0.083 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.35" upper="0.35" effort="1" velocity="20"/>
  </joint>
  <joint name="middle_mcp_flex" type="revolute">
    <parent link="middle_saddle"/>
    <child link="middle_proximal"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.35" upper="1.57" effort="1" velocity="20"/>
  </joint>
  <joint name="middle_pip" type="revolute">
    <parent link="middle_proximal"/>
    <child link="middle_intermediate"/>
    <origin xyz="0.049 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.10" upper="1.90" effort="1" velocity="20"/>
  </joint>
  <joint name="middle_dip" type="revolute">
    <parent link="middle_intermediate"/>
    <child link="middle_distal"/>
    <origin xyz="0.031 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.20" upper="1.40" effort="1" velocity="20"/>
  </joint>
  <joint name="ring_mcp_abd" type="revolute">
    <parent link="palm"/>
    <child link="ring_saddle"/>
    <origin xyz="0.077 -0.018 -0.003" rpy="0 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.26" upper="0.35" effort="1" velocity="20"/>
  </joint>
  <joint name="ring_mcp_flex" type="revolute">
    <parent link="ring_saddle"/>
    <child link="ring_proximal"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.35" upper="1.57" effort="1" velocity="20"/>
  </joint>
  <joint name="ring_pip" type="revolute">
    <parent link="ring_proximal"/>
    <child link="ring_intermediate"/>
    <origin xyz="0.045 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.10" upper="1.90" effort="1" velocity="20"/>
  </joint>
  <joint name="ring_dip" type="revolute">
    <parent link="ring_intermediate"/>
    <child link="ring_distal"/>
    <origin xyz="0.03 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.20" upper="1.40" effort="1" velocity="20"/>
  </joint>
  <joint name="little_mcp_abd" type="revolute">
    <parent link="palm"/>
    <child link="little_saddle"/>
    <origin xyz="0.069 -0.034 -0.008" rpy="0 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.26" upper="0.61" effort="1" velocity="20"/>
  </joint>
  <joint name="little_mcp_flex" type="revolute">
    <parent link="little_saddle"/>
    <child link="little_proximal"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.35" upper="1.57" effort="1" velocity="20"/>
  </joint>
  <joint name="little_pip" type="revolute">
    <parent link="little_proximal"/>
    <child link="little_intermediate"/>
    <origin xyz="0.037 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.10" upper="1.90" effort="1" velocity="20"/>
  </joint>
  <joint name="little_dip" type="revolute">
    <parent link="little_intermediate"/>
    <child link="little_distal"/>
    <origin xyz="0.021 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.20" upper="1.40" effort="1" velocity="20"/>
  </joint>
  <joint name="thumb_cmc_abd" type="revolute">
    <parent link="palm"/>
    <child link="thumb_saddle"/>
    <origin xyz="0.025 0.025 -0.01" rpy="-1.2 0.35 0.6"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.30" upper="0.60" effort="1" velocity="20"/>
  </joint>
  <joint name="thumb_cmc_flex" type="revolute">
    <parent link="thumb_saddle"/>
    <child link="thumb_metacarpal"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.40" upper="0.50" effort="1" velocity="20"/>
  </joint>
  <joint name="thumb_mcp" type="revolute">
    <parent link="thumb_metacarpal"/>
    <child link="thumb_proximal"/>
    <origin xyz="0.046 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.17" upper="1.05" effort="1" velocity="20"/>
  </joint>
  <joint name="thumb_ip" type="revolute">
    <parent link="thumb_proximal"/>
    <child link="thumb_distal"/>
    <origin xyz="0.036 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.26" upper="1.40" effort="1" velocity="20"/>
  </joint>

  <link name="marker_mc2_head"/>
  <joint name="marker_mc2_head_joint" type="fixed">
    <parent link="palm"/><child link="marker_mc2_head"/><origin xyz="0.072 0.021 0.012"/>
  </joint>
  <link name="marker_mc5_head"/>
  <joint name="marker_mc5_head_joint" type="fixed">
    <parent link="palm"/><child link="marker_mc5_head"/><origin xyz="0.062 -0.032 0.01"/>
  </joint>
  <link name="marker_mc3_base"/>
  <joint name="marker_mc3_base_joint" type="fixed">
    <parent link="palm"/><child link="marker_mc3_base"/><origin xyz="0.022 0 0.014"/>
  </joint>
  <link name="marker_index_proximal"/>
  <joint name="marker_index_proximal_joint" type="fixed">
    <parent link="index_proximal"/><child link="marker_index_proximal"/><origin xyz="0.0225 0 0.008"/>
  </joint>
  <link name="marker_index_intermediate"/>
  <joint name="marker_index_intermediate_joint" type="fixed">
    <parent link="index_intermediate"/><child link="marker_index_intermediate"/><origin xyz="0.0125 0 0.007"/>
  </joint>
  <link name="marker_index_distal"/>
  <joint name="marker_index_distal_joint" type="fixed">
    <parent link="index_distal"/><child link="marker_index_distal"/><origin xyz="0.009 0 0.006"/>
  </joint>
  <link name="marker_middle_proximal"/>
  <joint name="marker_middle_proximal_joint" type="fixed">
    <parent link="middle_proximal"/><child link="marker_middle_proximal"/><origin xyz="0.0245 0 0.008"/>
  </joint>
  <link name="marker_middle_intermediate"/>
  <joint name="marker_middle_intermediate_joint" type="fixed">
    <parent link="middle_intermediate"/><child link="marker_middle_intermediate"/><origin xyz="0.0155 0 0.007"/>
  </joint>
  <link name="marker_middle_distal"/>
  <joint name="marker_middle_distal_joint" type="fixed">
    <parent link="middle_distal"/><child link="marker_middle_distal"/><origin xyz="0.01 0 0.006"/>
  </joint>
  <link name="marker_ring_proximal"/>
  <joint name="marker_ring_proximal_joint" type="fixed">
    <parent link="ring_proximal"/><child link="marker_ring_proximal"/><origin xyz="0.0225 0 0.008"/>
  </joint>
  <link name="marker_ring_intermediate"/>
  <joint name="marker_ring_intermediate_joint" type="fixed">
    <parent link="ring_intermediate"/><child link="marker_ring_intermediate"/><origin xyz="0.015 0 0.007"/>
  </joint>
  <link name="marker_ring_distal"/>
  <joint name="marker_ring_distal_joint" type="fixed">
    <parent link="ring_distal"/><child link="marker_ring_distal"/><origin xyz="0.01 0 0.006"/>
  </joint>
  <link name="marker_little_proximal"/>
  <joint name="marker_little_proximal_joint" type="fixed">
    <parent link="little_proximal"/><child link="marker_little_proximal"/><origin xyz="0.0185 0 0.008"/>
  </joint>
  <link name="marker_little_intermediate"/>
  <joint name="marker_little_intermediate_joint" type="fixed">
    <parent link="little_intermediate"/><child link="marker_little_intermediate"/><origin xyz="0.0105 0 0.007"/>
  </joint>
  <link name="marker_little_distal"/>
  <joint name="marker_little_distal_joint" type="fixed">
    <parent link="little_distal"/><child link="marker_little_distal"/><origin xyz="0.0085 0 0.006"/>
  </joint>
  <link name="marker_thumb_metacarpal"/>
  <joint name="marker_thumb_metacarpal_joint" type="fixed">
    <parent link="thumb_metacarpal"/><child link="marker_thumb_metacarpal"/><origin xyz="0.023 0 0.008"/>
  </joint>
  <link name="marker_thumb_proximal"/>
  <joint name="marker_thumb_proximal_joint" type="fixed">
    <parent link="thumb_proximal"/><child link="marker_thumb_proximal"/><origin xyz="0.018 0 0.007"/>
  </joint>
  <link name="marker_thumb_distal"/>
  <joint name="marker_thumb_distal_joint" type="fixed">
    <parent link="thumb_distal"/><child link="marker_thumb_distal"/><origin xyz="0.0145 0 0.006"/>
  </joint>
</robot>
