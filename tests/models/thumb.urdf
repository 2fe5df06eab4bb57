<?xml version="1.0"?>
<!-- A thumb unlike the plugins: z along the bones, flexion about x, markers lateral of the bones (offset along
     the flexion axis), two base markers, one marker on the distal phalanx. Lengths in m, angles in rad. -->
<robot name="thumb">
  <link name="trapezium"/><link name="cmc_link"/><link name="meta"/><link name="prox"/><link name="dist"/>
  <joint name="cmc_fe" type="revolute"><parent link="trapezium"/><child link="cmc_link"/>
    <origin xyz="0 0 0.01" rpy="0 0 0"/><axis xyz="1 0 0"/><limit lower="-0.4" upper="0.8" effort="1" velocity="10"/></joint>
  <joint name="cmc_aa" type="revolute"><parent link="cmc_link"/><child link="meta"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-0.5" upper="0.5" effort="1" velocity="10"/></joint>
  <joint name="mp" type="revolute"><parent link="meta"/><child link="prox"/>
    <origin xyz="0 0 0.045" rpy="0 0 0"/><axis xyz="1 0 0"/><limit lower="-0.2" upper="1.2" effort="1" velocity="10"/></joint>
  <joint name="ip" type="revolute"><parent link="prox"/><child link="dist"/>
    <origin xyz="0 0 0.032" rpy="0 0 0"/><axis xyz="1 0 0"/><limit lower="-0.3" upper="1.3" effort="1" velocity="10"/></joint>
  <link name="marker_b1"/><joint name="jb1" type="fixed"><parent link="trapezium"/><child link="marker_b1"/><origin xyz="0.01 -0.012 0.0"/></joint>
  <link name="marker_b2"/><joint name="jb2" type="fixed"><parent link="trapezium"/><child link="marker_b2"/><origin xyz="0.01 0.012 -0.01"/></joint>
  <link name="marker_t1"/><joint name="jt1" type="fixed"><parent link="meta"/><child link="marker_t1"/><origin xyz="-0.009 0.004 0.015"/></joint>
  <link name="marker_t2"/><joint name="jt2" type="fixed"><parent link="meta"/><child link="marker_t2"/><origin xyz="-0.009 -0.004 0.035"/></joint>
  <link name="marker_t3"/><joint name="jt3" type="fixed"><parent link="prox"/><child link="marker_t3"/><origin xyz="-0.008 0.003 0.010"/></joint>
  <link name="marker_t4"/><joint name="jt4" type="fixed"><parent link="prox"/><child link="marker_t4"/><origin xyz="-0.008 -0.003 0.024"/></joint>
  <link name="marker_t5"/><joint name="jt5" type="fixed"><parent link="dist"/><child link="marker_t5"/><origin xyz="-0.006 0.0 0.018"/></joint>
</robot>
