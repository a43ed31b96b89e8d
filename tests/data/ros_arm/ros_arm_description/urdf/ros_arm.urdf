<?xml version="1.0" encoding="utf-8"?>
<!-- ROS-style URDF of spray-stack's test arm, as exported from a ROS description
     package (xacro expanded): world link, transmissions, STL meshes, package:// URIs,
     gazebo tags, a continuous last joint and no gun. Our own arm, not a vendor's. -->
<robot name="ros_arm" xmlns:xacro="http://www.ros.org/wiki/xacro">
  <material name="grey"><color rgba="0.6 0.6 0.6 1"/></material>
  <link name="world"/>
  <joint name="world_joint" type="fixed">
    <parent link="world"/><child link="base_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="base_link">
    <inertial><origin xyz="0 0 0"/><mass value="4"/>
      <inertia ixx="0.04" ixy="0" ixz="0" iyy="0.04" iyz="0" izz="0.04"/></inertial>
    <visual><geometry><mesh filename="package://ros_arm_description/meshes/visual/base_link.stl"/></geometry><material name="grey"/></visual>
    <collision><geometry><mesh filename="package://ros_arm_description/meshes/collision/base_link.stl"/></geometry></collision>
  </link>
  <link name="link1">
    <inertial><origin xyz="0 0 0"/><mass value="7"/>
      <inertia ixx="0.07" ixy="0" ixz="0" iyy="0.07" iyz="0" izz="0.07"/></inertial>
    <visual><geometry><mesh filename="package://ros_arm_description/meshes/visual/link1.stl"/></geometry><material name="grey"/></visual>
    <collision><geometry><mesh filename="package://ros_arm_description/meshes/collision/link1.stl"/></geometry></collision>
  </link>
  <link name="link2">
    <inertial><origin xyz="0 0 0"/><mass value="10"/>
      <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>
    <visual><geometry><mesh filename="package://ros_arm_description/meshes/visual/link2.stl"/></geometry><material name="grey"/></visual>
    <collision><geometry><mesh filename="package://ros_arm_description/meshes/collision/link2.stl"/></geometry></collision>
  </link>
  <link name="link3">
    <inertial><origin xyz="0 0 0"/><mass value="4"/>
      <inertia ixx="0.04" ixy="0" ixz="0" iyy="0.04" iyz="0" izz="0.04"/></inertial>
    <visual><geometry><mesh filename="package://ros_arm_description/meshes/visual/link3.stl"/></geometry><material name="grey"/></visual>
    <collision><geometry><mesh filename="package://ros_arm_description/meshes/collision/link3.stl"/></geometry></collision>
  </link>
  <link name="link4">
    <inertial><origin xyz="0 0 0"/><mass value="2"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.02"/></inertial>
    <visual><geometry><mesh filename="package://ros_arm_description/meshes/visual/link4.stl"/></geometry><material name="grey"/></visual>
    <collision><geometry><mesh filename="package://ros_arm_description/meshes/collision/link4.stl"/></geometry></collision>
  </link>
  <link name="link5">
    <inertial><origin xyz="0 0 0"/><mass value="2"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.02"/></inertial>
    <visual><geometry><mesh filename="package://ros_arm_description/meshes/visual/link5.stl"/></geometry><material name="grey"/></visual>
    <collision><geometry><mesh filename="package://ros_arm_description/meshes/collision/link5.stl"/></geometry></collision>
  </link>
  <link name="link6">
    <inertial><origin xyz="0 0 0"/><mass value="0.5"/>
      <inertia ixx="0.005" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.005"/></inertial>
    <visual><geometry><mesh filename="package://ros_arm_description/meshes/visual/link6.stl"/></geometry><material name="grey"/></visual>
    <collision><geometry><mesh filename="package://ros_arm_description/meshes/collision/link6.stl"/></geometry></collision>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/><child link="link1"/>
    <origin xyz="0 0 0.15" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="330" velocity="2.09"/>
    <dynamics damping="0.5" friction="0.1"/>
    <safety_controller k_velocity="10" k_position="15" soft_lower_limit="-6.2832" soft_upper_limit="6.2832"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0 0.16 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3.1416" upper="3.1416" effort="330" velocity="2.09"/>
    <dynamics damping="0.5" friction="0.1"/>
    <safety_controller k_velocity="10" k_position="15" soft_lower_limit="-3.1416" soft_upper_limit="3.1416"/>
  </joint>
  <joint name="joint3" type="revolute">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0 -0.13 0.58" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.9671" upper="2.9671" effort="150" velocity="3.14"/>
    <dynamics damping="0.5" friction="0.1"/>
    <safety_controller k_velocity="10" k_position="15" soft_lower_limit="-2.9671" soft_upper_limit="2.9671"/>
  </joint>
  <joint name="joint4" type="revolute">
    <parent link="link3"/><child link="link4"/>
    <origin xyz="0 0 0.52" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-6.2832" upper="6.2832" effort="56" velocity="3.14"/>
    <dynamics damping="0.5" friction="0.1"/>
    <safety_controller k_velocity="10" k_position="15" soft_lower_limit="-6.2832" soft_upper_limit="6.2832"/>
  </joint>
  <joint name="joint5" type="revolute">
    <parent link="link4"/><child link="link5"/>
    <origin xyz="0 0.11 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="56" velocity="3.14"/>
    <dynamics damping="0.5" friction="0.1"/>
    <safety_controller k_velocity="10" k_position="15" soft_lower_limit="-6.2832" soft_upper_limit="6.2832"/>
  </joint>
  <joint name="joint6" type="continuous">
    <parent link="link5"/><child link="link6"/>
    <origin xyz="0 0 0.10" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit effort="56" velocity="3.14"/>
    <dynamics damping="0.5" friction="0.1"/>
    <safety_controller k_velocity="10" k_position="15" soft_lower_limit="-6.2" soft_upper_limit="6.2"/>
  </joint>
  <link name="tool0"/>
  <joint name="link6-tool0_fixed_joint" type="fixed">
    <parent link="link6"/><child link="tool0"/>
    <origin xyz="0 0.08 0" rpy="-1.5707963267948966 0 0"/>
  </joint>
  <transmission name="joint1_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="joint1"><hardwareInterface>hardware_interface/PositionJointInterface</hardwareInterface></joint>
    <actuator name="joint1_motor"><hardwareInterface>hardware_interface/PositionJointInterface</hardwareInterface><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <transmission name="joint2_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="joint2"><hardwareInterface>hardware_interface/PositionJointInterface</hardwareInterface></joint>
    <actuator name="joint2_motor"><hardwareInterface>hardware_interface/PositionJointInterface</hardwareInterface><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <transmission name="joint3_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="joint3"><hardwareInterface>hardware_interface/PositionJointInterface</hardwareInterface></joint>
    <actuator name="joint3_motor"><hardwareInterface>hardware_interface/PositionJointInterface</hardwareInterface><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <transmission name="joint4_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="joint4"><hardwareInterface>hardware_interface/PositionJointInterface</hardwareInterface></joint>
    <actuator name="joint4_motor"><hardwareInterface>hardware_interface/PositionJointInterface</hardwareInterface><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <transmission name="joint5_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="joint5"><hardwareInterface>hardware_interface/PositionJointInterface</hardwareInterface></joint>
    <actuator name="joint5_motor"><hardwareInterface>hardware_interface/PositionJointInterface</hardwareInterface><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <transmission name="joint6_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="joint6"><hardwareInterface>hardware_interface/PositionJointInterface</hardwareInterface></joint>
    <actuator name="joint6_motor"><hardwareInterface>hardware_interface/PositionJointInterface</hardwareInterface><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <gazebo><plugin name="gazebo_ros_control" filename="libgazebo_ros_control.so"><robotNamespace>/ros_arm</robotNamespace></plugin></gazebo>
  <gazebo reference="link2"><material>Gazebo/Grey</material></gazebo>
</robot>
