<?xml version="1.0"?>
<!-- A 2F-85-like parallel gripper carrying two Tac3D pads. Base frame = the UR5e flange (tool0);
     the TCP (pad centre) is 0.15 m along z. Fingers: two prismatic joints along the gripper y axis whose
     value is the half opening (0 .. 42.5 mm, stroke 85 mm), driven mirrored by the twin (Bullet ignores
     URDF mimic tags). left_pad / right_pad are the Tac3D sensor frames: z out of the elastomer (towards
     the other finger), x along the approach axis; the domed elastomer apex is 11 mm above the pad frame.
     Mass about 0.92 kg. No collision shapes: the pads interact with the object only through the twin's
     tactile patch model. -->
<robot name="gripper_2f85_tac3d">
  <material name="black"><color rgba="0.15 0.15 0.15 1"/></material>
  <material name="gel"><color rgba="0.85 0.85 0.9 1"/></material>
  <link name="gripper_base">
    <inertial><origin xyz="0 0 0.06"/><mass value="0.8"/><inertia ixx="0.0012" iyy="0.0012" izz="0.0008" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.055"/><geometry><cylinder radius="0.038" length="0.11"/></geometry><material name="black"/></visual>
  </link>
  <joint name="left_finger_joint" type="prismatic">
    <parent link="gripper_base"/><child link="left_finger"/>
    <origin xyz="0 0 0.15" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="0" upper="0.0425" effort="235" velocity="0.075"/>
  </joint>
  <link name="left_finger">
    <inertial><origin xyz="0 0.02 -0.02"/><mass value="0.06"/><inertia ixx="1e-5" iyy="1e-5" izz="1e-5" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0.019 -0.015"/><geometry><box size="0.024 0.008 0.05"/></geometry><material name="black"/></visual>
  </link>
  <joint name="left_pad_joint" type="fixed">
    <parent link="left_finger"/><child link="left_pad"/>
    <!-- sensor frame: origin 11 mm behind the apex, z = -y_gripper, x = z_gripper -->
    <origin xyz="0 0.011 0" rpy="1.5707963267948966 -1.5707963267948966 0"/>
  </joint>
  <link name="left_pad">
    <inertial><mass value="0.01"/><inertia ixx="1e-6" iyy="1e-6" izz="1e-6" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.0075"/><geometry><box size="0.02 0.02 0.007"/></geometry><material name="gel"/></visual>
  </link>
  <joint name="right_finger_joint" type="prismatic">
    <parent link="gripper_base"/><child link="right_finger"/>
    <origin xyz="0 0 0.15" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.0425" effort="235" velocity="0.075"/>
  </joint>
  <link name="right_finger">
    <inertial><origin xyz="0 -0.02 -0.02"/><mass value="0.06"/><inertia ixx="1e-5" iyy="1e-5" izz="1e-5" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 -0.019 -0.015"/><geometry><box size="0.024 0.008 0.05"/></geometry><material name="black"/></visual>
  </link>
  <joint name="right_pad_joint" type="fixed">
    <parent link="right_finger"/><child link="right_pad"/>
    <!-- sensor frame: z = +y_gripper, x = z_gripper -->
    <origin xyz="0 -0.011 0" rpy="-1.5707963267948966 -1.5707963267948966 0"/>
  </joint>
  <link name="right_pad">
    <inertial><mass value="0.01"/><inertia ixx="1e-6" iyy="1e-6" izz="1e-6" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.0075"/><geometry><box size="0.02 0.02 0.007"/></geometry><material name="gel"/></visual>
  </link>
</robot>
