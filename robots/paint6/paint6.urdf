<?xml version="1.0"?>
<!--
  paint6: a generic 6-axis industrial paint robot of the 2 m reach class
  (compare Yaskawa MPX2600, FANUC P-50iB, ABB IRB 5500 in size and speed).
  Our own description, not a vendor model. Units: m, kg, rad, rad/s.
  Kinematics: shoulder height 0.75 m, shoulder offset 0.15 m, upper arm 0.85 m,
  elbow offset 0.12 m, forearm 0.95 m to a spherical wrist (axes 4, 5, 6 meet
  at the wrist centre), wrist centre to flange 0.10 m. Reach (joint 1 axis to the
  wrist centre) 1.96 m. A spray gun is fixed to the flange with its spray axis tilted 45 deg
  from the flange (joint 6) axis. Frame "tcp" sits at the nozzle; its +z axis is
  the spray direction. Collision geometry: boxes and cylinders only.
  Position limits and velocities are repeated in robot.yaml (the planner uses
  robot.yaml for velocity and acceleration). Efforts (N m, the drives' peak torque) are
  sized on this arm's own masses: the largest gravity load over the joint ranges plus the
  largest diagonal inertia times robot.yaml's acceleration, with about 1.3x to 5x reserve
  (docs/robot.md, "Torque"); the planner keeps every joint's torque below them.
-->
<robot name="paint6">
  <material name="orange"><color rgba="0.95 0.45 0.05 1"/></material>
  <material name="grey"><color rgba="0.3 0.3 0.3 1"/></material>

  <link name="base_link">
    <inertial><origin xyz="0 0 0.2"/><mass value="120"/>
      <inertia ixx="3" ixy="0" ixz="0" iyy="3" iyz="0" izz="3"/></inertial>
    <visual><origin xyz="0 0 0.2"/><geometry><cylinder radius="0.25" length="0.4"/></geometry>
      <material name="grey"/></visual>
    <collision name="base_link_c"><origin xyz="0 0 0.2"/>
      <geometry><cylinder radius="0.25" length="0.4"/></geometry></collision>
  </link>

  <joint name="joint_1" type="revolute">
    <parent link="base_link"/><child link="link_1"/>
    <origin xyz="0 0 0.45" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9671" upper="2.9671" velocity="2.618" effort="1500"/>
  </joint>
  <link name="link_1">
    <inertial><origin xyz="0.05 0 0.15"/><mass value="80"/>
      <inertia ixx="1.5" ixy="0" ixz="0" iyy="1.5" iyz="0" izz="1.5"/></inertial>
    <visual><origin xyz="0.05 0 0.12"/><geometry><box size="0.45 0.38 0.24"/></geometry>
      <material name="orange"/></visual>
    <collision name="link_1_c"><origin xyz="0.05 0 0.12"/>
      <geometry><box size="0.45 0.38 0.24"/></geometry></collision>
  </link>

  <joint name="joint_2" type="revolute">
    <parent link="link_1"/><child link="link_2"/>
    <origin xyz="0.15 0 0.30" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.5708" upper="2.3562" velocity="2.618" effort="2000"/>
  </joint>
  <link name="link_2">
    <inertial><origin xyz="0 0 0.425"/><mass value="45"/>
      <inertia ixx="2.7" ixy="0" ixz="0" iyy="2.7" iyz="0" izz="0.3"/></inertial>
    <visual><origin xyz="0 0 0.425"/><geometry><box size="0.16 0.16 0.97"/></geometry>
      <material name="orange"/></visual>
    <collision name="link_2_c"><origin xyz="0 0 0.425"/>
      <geometry><box size="0.16 0.16 0.97"/></geometry></collision>
  </link>

  <joint name="joint_3" type="revolute">
    <parent link="link_2"/><child link="link_3"/>
    <origin xyz="0 0 0.85" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.5708" upper="2.9671" velocity="2.792" effort="800"/>
  </joint>
  <link name="link_3">
    <inertial><origin xyz="0.05 0 0.08"/><mass value="25"/>
      <inertia ixx="0.5" ixy="0" ixz="0" iyy="0.5" iyz="0" izz="0.5"/></inertial>
    <visual><origin xyz="0.05 0 0.10"/><geometry><box size="0.30 0.20 0.24"/></geometry>
      <material name="orange"/></visual>
    <collision name="link_3_c"><origin xyz="0.05 0 0.10"/>
      <geometry><box size="0.30 0.20 0.24"/></geometry></collision>
  </link>

  <joint name="joint_4" type="revolute">
    <parent link="link_3"/><child link="link_4"/>
    <origin xyz="0.25 0 0.12" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-5.2360" upper="5.2360" velocity="6.283" effort="80"/>
  </joint>
  <link name="link_4">
    <inertial><origin xyz="0.35 0 0"/><mass value="17"/>
      <inertia ixx="0.05" ixy="0" ixz="0" iyy="0.7" iyz="0" izz="0.7"/></inertial>
    <visual><origin xyz="0.32 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.065" length="0.64"/></geometry><material name="orange"/></visual>
    <collision name="link_4_c"><origin xyz="0.32 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.065" length="0.64"/></geometry></collision>
  </link>

  <joint name="joint_5" type="revolute">
    <parent link="link_4"/><child link="link_5"/>
    <origin xyz="0.70 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.2689" upper="2.2689" velocity="6.283" effort="60"/>
  </joint>
  <link name="link_5">
    <inertial><origin xyz="0.03 0 0"/><mass value="5"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.02"/></inertial>
    <visual><origin xyz="0 0 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.06" length="0.12"/></geometry><material name="grey"/></visual>
    <collision name="link_5_c"><origin xyz="0 0 0" rpy="1.5708 0 0"/>
      <geometry><cylinder radius="0.06" length="0.12"/></geometry></collision>
  </link>

  <joint name="joint_6" type="revolute">
    <parent link="link_5"/><child link="link_6"/>
    <origin xyz="0.10 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-6.2832" upper="6.2832" velocity="8.727" effort="30"/>
  </joint>
  <link name="link_6">
    <inertial><origin xyz="0.01 0 0"/><mass value="1"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/></inertial>
    <visual><origin xyz="0.01 0 0" rpy="0 1.5708 0"/>
      <geometry><cylinder radius="0.05" length="0.02"/></geometry><material name="grey"/></visual>
  </link>

  <!-- Spray gun: adapter along the flange axis, then the gun body tilted 45 deg
       about the flange y axis. gun_link's +z axis is the spray axis. -->
  <joint name="flange_to_gun" type="fixed">
    <parent link="link_6"/><child link="gun_link"/>
    <origin xyz="0.08 0 0" rpy="0 2.3562 0"/>
  </joint>
  <link name="gun_link">
    <inertial><origin xyz="0 0 0.08"/><mass value="2.5"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.003"/></inertial>
    <visual><origin xyz="0 0 0.08"/><geometry><box size="0.07 0.06 0.20"/></geometry>
      <material name="grey"/></visual>
    <collision name="gun_c"><origin xyz="0 0 0.08"/>
      <geometry><box size="0.07 0.06 0.20"/></geometry></collision>
    <visual><origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.06"/></geometry><material name="grey"/></visual>
  </link>
  <joint name="gun_to_tcp" type="fixed">
    <parent link="gun_link"/><child link="tcp"/>
    <origin xyz="0 0 0.20" rpy="0 0 0"/>
  </joint>
  <link name="tcp"/>
</robot>
