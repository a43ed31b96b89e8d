# ros_arm: the ROS-style test arm. Its URDF is used exactly as a ROS package has it
# (ros_arm_description/urdf/ros_arm.urdf: world link, transmissions, STL meshes,
# package:// URIs); the gun is mounted here, not in the URDF.
name: ros_arm
urdf: ros_arm_description/urdf/ros_arm.urdf
package_path: [.]              # folders holding ROS packages (relative to this file)
base_link: base_link
tcp_frame: tcp                 # made by `tool` below
spray_axis: [0, 0, 1]          # the gun sprays along the TCP frame's +z
joints:
  joint1: {velocity_deg_s: 120, acceleration_deg_s2: 300}
  joint2: {velocity_deg_s: 120, acceleration_deg_s2: 300}
  joint3: {velocity_deg_s: 180, acceleration_deg_s2: 400}
  joint4: {velocity_deg_s: 180, acceleration_deg_s2: 600}
  joint5: {velocity_deg_s: 180, acceleration_deg_s2: 600}
  # continuous in the URDF: the cable set limits it here
  joint6: {velocity_deg_s: 180, acceleration_deg_s2: 600, position_deg: [-360, 360]}
home_deg: [0, 30, 60, 30, 0, 0]
tool:                          # the gun on the flange, as an offline-programming tool
  flange: tool0
  link: gun
  pose: {xyz: [0, 0, 0.02], rpy_deg: [0, 30, 0]}   # gun frame in the flange frame
  tcp: {xyz: [0, 0, 0.20], rpy_deg: [0, 0, 0]}     # nozzle in the gun frame
  mass_kg: 1.5
  collision:
    - {box: [0.05, 0.05, 0.16], xyz: [0, 0, 0.09]}
self_collision:
  - [gun, base_link]
  - [gun, link1]
  - [gun, link2]
gun:
  name: compact automatic gun, 30 deg head
  tilt_deg: 30
  standoff_m: 0.10
  valve_open_delay_s: 0.04
  valve_close_delay_s: 0.03
