<robot name="one"><link name="a"/><link name="b"/>
<joint name="j" type="revolute"><parent link="a"/><child link="b"/><origin xyz="0 0 0.1"/><axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
<link name="marker_p"/><joint name="mp" type="fixed"><parent link="b"/><child link="marker_p"/><origin xyz="0.05 0 0"/></joint>
<link name="marker_r"/><joint name="mr" type="fixed"><parent link="a"/><child link="marker_r"/><origin xyz="0.05 0 0"/></joint>
</robot>
