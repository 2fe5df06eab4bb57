<?xml version="1.0"?>
<!-- The index finger of Yun, Agarwal & Deshpande: MCP saddle (abduction + flexion about
     intersecting axes), PIP and DIP hinges, 7 markers a few mm dorsal of the bones.
     Frames: x along the finger (distal), y lateral (radial), z dorsal. Flexion is positive
     about +y (the tip moves palmar, -z). Lengths in m, angles in rad. -->
<robot name="index_finger">
  <link name="metacarpal"/>
  <link name="mcp_saddle"/>
  <link name="proximal"/>
  <link name="intermediate"/>
  <link name="distal"/>

  <joint name="mcp_abd" type="revolute">
    <parent link="metacarpal"/>
    <child link="mcp_saddle"/>
    <origin xyz="0.065 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.35" upper="0.35" effort="1" velocity="20"/>
  </joint>
  <joint name="mcp_flex" type="revolute">
    <parent link="mcp_saddle"/>
    <child link="proximal"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.35" upper="1.57" effort="1" velocity="20"/>
  </joint>
  <joint name="pip_flex" type="revolute">
    <parent link="proximal"/>
    <child link="intermediate"/>
    <origin xyz="0.045 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.10" upper="1.75" effort="1" velocity="20"/>
  </joint>
  <joint name="dip_flex" type="revolute">
    <parent link="intermediate"/>
    <child link="distal"/>
    <origin xyz="0.025 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.20" upper="1.40" effort="1" velocity="20"/>
  </joint>

  <link name="marker_m1"/>
  <joint name="marker_m1_joint" type="fixed">
    <parent link="metacarpal"/><child link="marker_m1"/><origin xyz="0.020 0.008 0.010"/>
  </joint>
  <link name="marker_m2"/>
  <joint name="marker_m2_joint" type="fixed">
    <parent link="metacarpal"/><child link="marker_m2"/><origin xyz="0.045 -0.008 0.010"/>
  </joint>
  <link name="marker_m3"/>
  <joint name="marker_m3_joint" type="fixed">
    <parent link="proximal"/><child link="marker_m3"/><origin xyz="0.012 0.003 0.009"/>
  </joint>
  <link name="marker_m4"/>
  <joint name="marker_m4_joint" type="fixed">
    <parent link="proximal"/><child link="marker_m4"/><origin xyz="0.032 -0.003 0.008"/>
  </joint>
  <link name="marker_m5"/>
  <joint name="marker_m5_joint" type="fixed">
    <parent link="intermediate"/><child link="marker_m5"/><origin xyz="0.007 -0.003 0.007"/>
  </joint>
  <link name="marker_m6"/>
  <joint name="marker_m6_joint" type="fixed">
    <parent link="intermediate"/><child link="marker_m6"/><origin xyz="0.018 0.003 0.007"/>
  </joint>
  <link name="marker_m7"/>
  <joint name="marker_m7_joint" type="fixed">
    <parent link="distal"/><child link="marker_m7"/><origin xyz="0.015 0 0.006"/>
  </joint>
</robot>
