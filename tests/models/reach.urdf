<?xml version="1.0"?>
<!-- A robot finger of our own: abduction, then two flexions; the last one turns ±180° and carries a long link with markers only. -->
<robot name="reach">
  <link name="mount"/>
  <link name="knuckle"/>
  <link name="upper"/>
  <link name="lower"/>
  <joint name="abduction" type="revolute">
    <parent link="mount"/><child link="knuckle"/><origin xyz="0 0 0.25"/><axis xyz="1 0 0"/>
    <limit lower="-1.5708" upper="1.5708" effort="1" velocity="1"/>
  </joint>
  <joint name="shoulder" type="revolute">
    <parent link="knuckle"/><child link="upper"/><origin xyz="0 -0.015 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.5708" upper="1.5708" effort="1" velocity="1"/>
  </joint>
  <joint name="elbow" type="revolute">
    <parent link="upper"/><child link="lower"/><origin xyz="0 -0.035 -0.16"/><axis xyz="0 1 0"/>
    <limit lower="-3.1416" upper="3.1416" effort="1" velocity="1"/>
  </joint>
</robot>
