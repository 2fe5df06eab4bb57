<?xml version="1.0"?>
<!-- A test chain: revolute, prismatic, continuous, a fixed joint in between, and a locked joint. -->
<robot name="chain">
  <link name="root"/>
  <link name="a"/>
  <link name="b"/>
  <link name="b_fixed"/>
  <link name="c"/>
  <link name="d"/>
  <joint name="j_rev" type="revolute">
    <parent link="root"/><child link="a"/>
    <origin xyz="0.1 0.02 0" rpy="0.1 0.2 0.3"/><axis xyz="0 0.6 0.8"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
  <joint name="j_pri" type="prismatic">
    <parent link="a"/><child link="b"/>
    <origin xyz="0.05 0 0.01" rpy="0 0 0.4"/><axis xyz="1 0 0"/>
    <limit lower="-0.02" upper="0.05" effort="1" velocity="1"/>
  </joint>
  <joint name="j_fix" type="fixed">
    <parent link="b"/><child link="b_fixed"/><origin xyz="0.01 0.01 0" rpy="0.3 0 0"/>
  </joint>
  <joint name="j_cont" type="continuous">
    <parent link="b_fixed"/><child link="c"/>
    <origin xyz="0.04 0 0" rpy="0 0.5 0"/><axis xyz="0 0 1"/>
  </joint>
  <joint name="j_locked" type="revolute">
    <parent link="c"/><child link="d"/>
    <origin xyz="0.03 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
  <link name="marker_r1"/>
  <joint name="marker_r1_joint" type="fixed"><parent link="root"/><child link="marker_r1"/><origin xyz="0.01 0.02 0.03"/></joint>
  <link name="marker_d1"/>
  <joint name="marker_d1_joint" type="fixed"><parent link="d"/><child link="marker_d1"/><origin xyz="0.02 0.01 -0.01"/></joint>
  <link name="marker_a1"/>
  <joint name="marker_a1_joint" type="fixed"><parent link="a"/><child link="marker_a1"/><origin xyz="0.02 0.01 0.01"/></joint>
  <link name="marker_c1"/>
  <joint name="marker_c1_joint" type="fixed"><parent link="c"/><child link="marker_c1"/><origin xyz="0.01 -0.01 0.02"/></joint>
  <link name="marker_b1"/>
  <joint name="marker_b1_joint" type="fixed"><parent link="b_fixed"/><child link="marker_b1"/><origin xyz="0.0 0.02 0.0"/></joint>
</robot>
