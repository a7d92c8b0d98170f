<?xml version="1.0"?>
<!-- A table: a static 1.2 x 0.8 x 0.05 m slab whose top surface is the link frame's z = 0 plane. -->
<robot name="table">
  <link name="table_top">
    <inertial><mass value="0"/><inertia ixx="0" iyy="0" izz="0" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 -0.025"/><geometry><box size="1.2 0.8 0.05"/></geometry><material name="wood"><color rgba="0.7 0.55 0.4 1"/></material></visual>
    <collision><origin xyz="0 0 -0.025"/><geometry><box size="1.2 0.8 0.05"/></geometry></collision>
  </link>
</robot>
