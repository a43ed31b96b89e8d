<?xml version="1.0"?>
<!--
  orbit6: a 1.3 m reach 6-DOF arm with an offset (non-spherical) wrist, in the style
  of collaborative arms; spray-stack's second robot, used to test that any 6-DOF
  URDF with a named TCP frame works through robot.yaml. Our own description.
  Zero configuration: arm straight up. Joint names, base link and TCP frame name are
  deliberately different from paint6. The gun is tilted 30 deg from the flange axis.
  Frame "nozzle": +x is the spray direction (see spray_axis in robot.yaml).
-->
<robot name="orbit6">
  <link name="base">
    <inertial><origin xyz="0 0 0.05"/><mass value="4"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <collision><origin xyz="0 0 0.06"/><geometry><cylinder radius="0.09" length="0.12"/></geometry></collision>
  </link>
  <joint name="shoulder_pan" type="revolute">
    <parent link="base"/><child link="shoulder"/>
    <origin xyz="0 0 0.18"/><axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" velocity="2.094" effort="330"/>
  </joint>
  <link name="shoulder">
    <inertial><mass value="7"/><inertia ixx="0.03" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.02"/></inertial>
    <collision><origin xyz="0 0.06 0" rpy="1.5708 0 0"/><geometry><cylinder radius="0.075" length="0.18"/></geometry></collision>
  </link>
  <joint name="shoulder_lift" type="revolute">
    <parent link="shoulder"/><child link="upper_arm"/>
    <origin xyz="0 0.17 0"/><axis xyz="0 1 0"/>
    <limit lower="-3.1416" upper="3.1416" velocity="2.094" effort="330"/>
  </joint>
  <link name="upper_arm">
    <inertial><origin xyz="0 0 0.3"/><mass value="13"/>
      <inertia ixx="0.4" ixy="0" ixz="0" iyy="0.4" iyz="0" izz="0.03"/></inertial>
    <collision><origin xyz="0 0 0.3"/><geometry><cylinder radius="0.06" length="0.50"/></geometry></collision>
  </link>
  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/><child link="forearm"/>
    <origin xyz="0 -0.14 0.60"/><axis xyz="0 1 0"/>
    <limit lower="-2.9671" upper="2.9671" velocity="3.142" effort="150"/>
  </joint>
  <link name="forearm">
    <inertial><origin xyz="0 0 0.27"/><mass value="4"/>
      <inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.01"/></inertial>
    <collision><origin xyz="0 0 0.28"/><geometry><cylinder radius="0.045" length="0.44"/></geometry></collision>
  </link>
  <joint name="wrist_1" type="revolute">
    <parent link="forearm"/><child link="wrist_1_link"/>
    <origin xyz="0 0.12 0.55"/><axis xyz="0 1 0"/>
    <limit lower="-6.2832" upper="6.2832" velocity="3.142" effort="56"/>
  </joint>
  <link name="wrist_1_link">
    <inertial><mass value="2"/><inertia ixx="0.003" ixy="0" ixz="0" iyy="0.003" iyz="0" izz="0.003"/></inertial>
  </link>
  <joint name="wrist_2" type="revolute">
    <parent link="wrist_1_link"/><child link="wrist_2_link"/>
    <origin xyz="0 0 0.11"/><axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" velocity="3.142" effort="56"/>
  </joint>
  <link name="wrist_2_link">
    <inertial><mass value="2"/><inertia ixx="0.003" ixy="0" ixz="0" iyy="0.003" iyz="0" izz="0.003"/></inertial>
    <collision><origin xyz="0 0 0" rpy="1.5708 0 0"/><geometry><cylinder radius="0.045" length="0.12"/></geometry></collision>
  </link>
  <joint name="wrist_3" type="revolute">
    <parent link="wrist_2_link"/><child link="tool0"/>
    <origin xyz="0 0.10 0"/><axis xyz="0 1 0"/>
    <limit lower="-6.2832" upper="6.2832" velocity="3.142" effort="56"/>
  </joint>
  <link name="tool0">
    <inertial><mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
  </link>
  <!-- Gun: flange axis is tool0 +y; the gun body points 30 deg off it. -->
  <joint name="tool0_to_gun" type="fixed">
    <parent link="tool0"/><child link="gun"/>
    <origin xyz="0 0.04 0" rpy="0 0 1.0472"/>
  </joint>
  <link name="gun">
    <inertial><origin xyz="0.08 0 0"/><mass value="1.5"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.005"/></inertial>
    <collision><origin xyz="0.08 0 0"/><geometry><box size="0.15 0.05 0.05"/></geometry></collision>
  </link>
  <joint name="gun_to_nozzle" type="fixed">
    <parent link="gun"/><child link="nozzle"/>
    <origin xyz="0.17 0 0"/>
  </joint>
  <link name="nozzle"/>
</robot>
