# orbit6: a second, different 6-DOF arm (offset wrist, 1.3 m reach) proving that
# spray-stack takes any 6-DOF URDF with a named TCP frame through this file.
name: orbit6
urdf: orbit6.urdf
base_link: base
tcp_frame: nozzle
spray_axis: [1, 0, 0]        # this gun sprays along the nozzle frame's +x
joints:
  shoulder_pan:  {velocity_deg_s: 120, acceleration_deg_s2: 300}
  shoulder_lift: {velocity_deg_s: 120, acceleration_deg_s2: 300}
  elbow:         {velocity_deg_s: 180, acceleration_deg_s2: 400, position_deg: [-165, 165]}
  wrist_1:       {velocity_deg_s: 180, acceleration_deg_s2: 600}
  wrist_2:       {velocity_deg_s: 180, acceleration_deg_s2: 600}
  wrist_3:       {velocity_deg_s: 180, acceleration_deg_s2: 600}
home_deg: [0, 30, 60, 30, 0, 0]
gun:
  name: compact automatic gun, 30 deg head
  tilt_deg: 30
  standoff_m: 0.10
  valve_open_delay_s: 0.04
  valve_close_delay_s: 0.03
  # paint and air set-points for the planned film, commanded by the valve driver before the
  # first open (stack/motion/setpoints.py, docs/plc.md)
  flow_ml_min: 200           # paint flow the deposition model stands for
  full_flow_ml_min: 400      # the supply's flow at a 100 % set-point
  atomising_air: 0.5         # fraction of full atomising air
  fan_air: 0.4               # fraction of full fan (shaping) air
