# paint6: spray-stack's generic 2 m class 6-axis paint robot (our own description).
# Limits are in the range of published data sheets of 6-axis paint robots of this
# size class (base axes 120-180 deg/s, wrist axes 360-600 deg/s); accelerations are
# not published by vendors and are estimated (see docs/robot.md).
name: paint6
urdf: paint6.urdf            # relative to this file
base_link: base_link         # welded to the cell at the base pose
tcp_frame: tcp               # frame at the nozzle
spray_axis: [0, 0, 1]        # spray direction in the TCP frame
joints:                      # position limits come from the URDF unless position_deg is given
  joint_1: {velocity_deg_s: 150, acceleration_deg_s2: 400}
  joint_2: {velocity_deg_s: 150, acceleration_deg_s2: 400}
  joint_3: {velocity_deg_s: 160, acceleration_deg_s2: 450}
  joint_4: {velocity_deg_s: 360, acceleration_deg_s2: 1200}
  joint_5: {velocity_deg_s: 360, acceleration_deg_s2: 1200}
  joint_6: {velocity_deg_s: 500, acceleration_deg_s2: 1600}
home_deg: [0, 0, 0, 0, 45, 0]
self_collision:              # robot-internal pairs that are checked (all others filtered)
  - [gun_link, base_link]
  - [gun_link, link_1]
  - [gun_link, link_2]
gun:
  name: generic air-spray gun, 45 deg head
  tilt_deg: 45
  standoff_m: 0.10
  valve_open_delay_s: 0.06
  valve_close_delay_s: 0.04
  # paint and air set-points for the planned film, commanded by the valve driver before the
  # first open (stack/motion/setpoints.py, docs/plc.md)
  flow_ml_min: 300           # paint flow the deposition model stands for
  full_flow_ml_min: 600      # the supply's flow at a 100 % set-point
  atomising_air: 0.6         # fraction of full atomising air
  fan_air: 0.5               # fraction of full fan (shaping) air
