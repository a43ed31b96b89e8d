# A small panel (0.36 m x 0.2 m, 4 strokes, ~11 s) on a cell wired as a real one: paint6 on six
# CiA 402 drives on SocketCAN can0, the spray valve and cell I/O on the paint-supply PLC at
# 192.168.10.20:502. `spraystack virtual-cell` serves the same cell in a process of its own on
# the transports under virtual_cell.replaces (CAN served on 127.0.0.1 only, the PLC on
# 127.0.0.1:15020); `spraystack deploy ... --virtual` talks to those instead. Nothing else
# differs between the two. Commissioning procedure: docs/deploy.md.
cell: {name: virtual-panel-cell}
workpiece:
  mesh: virtual_panel.obj
  units: m
  pose: {xyz: [0, 0, 0], rpy_deg: [0, 0, 0]}
  spray_side: [0, 0, 1]
robot:
  description: paint6
  base_pose: {xyz: [-1.2, 0, -0.35], rpy_deg: [0, 0, 0]}
paint: {model: parabolic, radius_mm: 60, target_um: 50, tolerance_um: 10}
raster: {standoff_mm: 100, step_mm: 10, lead_mm: 80}
planner:
  ttoi: {method: aco, granularity: stroke, seed: 0, retract_mm: 50}
  ik: {angle_tol_deg: 1.0}
  # 8 ms: the virtual cell and the stack share a 2-core host with other work (a real cell: 4 ms)
  timing: {control_period_s: 0.008}
# the stack runs in real time against another process on an ordinary host (20-45 ms hiccups):
# wide margins everywhere (a 40 ms late TPDO at 1.4 rad/s is 3 deg of following error);
executor: {watchdog_periods: 20, following_error_deg: 8}  # 2 and 3 on a real-time host
hardware:
  arm:
    driver: canopen-402
    bus: {interface: socketcan, channel: can0, bitrate: 1000000}
    joints:
      joint_1: {node_id: 1, counts_per_rev: 1048576, gear_ratio: 120, sign: 1}
      joint_2: {node_id: 2, counts_per_rev: 1048576, gear_ratio: 120, sign: -1}
      joint_3: {node_id: 3, counts_per_rev: 1048576, gear_ratio: 100, sign: 1}
      joint_4: {node_id: 4, counts_per_rev: 1048576, gear_ratio: 80, sign: 1}
      joint_5: {node_id: 5, counts_per_rev: 1048576, gear_ratio: 80, sign: -1}
      joint_6: {node_id: 6, counts_per_rev: 1048576, gear_ratio: 50, sign: 1}
    heartbeat_ms: 250                 # consumer limit 1.5 x: 375 ms (a loaded host misses 100 ms)
    tpdo_max_age_cycles: 30           # 240 ms: a TPDO older than that is a fault
    sync_loss_timeout_ms: 300         # the drives stop when SYNC stops this long
    following_error_timeout_ms: 100
    boot_timeout_s: 3.0
  valve: &plc
    driver: modbus-plc
    host: 192.168.10.20
    port: 502
    device_id: 1
    timeout_s: 0.25
    max_snapshot_age_s: 0.3           # older PLC feedback is a fault (real cell: 0.04)
    watchdog_s: 0.5                   # the PLC closes the valve 500 ms after the heartbeat stops
    paint_pressure_min: 1.5
    round_trip_samples: 50
    post_purge_s: 0.5                 # air on after the valve closed at the end of a program
    register_map:                     # the contract (docs/plc.md) + its optional entries:
      commands:                       # the program handshake and the line's signals
        valve_open:             {table: coil, address: 0}
        atomising_air_on:       {table: coil, address: 1}
        fan_air_on:             {table: coil, address: 2}
        cycle_done:             {table: coil, address: 3}
        program_active:         {table: coil, address: 4}
        flow_setpoint:          {table: holding_register, address: 0, type: uint16, scale: 10000, unit: fraction}
        atomising_air_setpoint: {table: holding_register, address: 1, type: uint16, scale: 10000, unit: fraction}
        fan_air_setpoint:       {table: holding_register, address: 2, type: uint16, scale: 10000, unit: fraction}
        heartbeat:              {table: holding_register, address: 3, type: uint16}
        result_code:            {table: holding_register, address: 4, type: uint16}
      feedback:
        valve_open:             {table: discrete_input, address: 0}
        estop_chain_closed:     {table: discrete_input, address: 1}
        door_closed:            {table: discrete_input, address: 2}
        plc_ready:              {table: discrete_input, address: 3}
        part_present:           {table: discrete_input, address: 4}
        cycle_start:            {table: discrete_input, address: 5}
        operator_reset:         {table: discrete_input, address: 6}
        flow:                   {table: input_register, address: 0, type: float32, unit: fraction}
        paint_pressure:         {table: input_register, address: 2, type: uint16, scale: 100, unit: bar}
        fault_code:             {table: input_register, address: 3, type: uint16}
  io: *plc
deploy:
  directory: deploy/virtual-panel     # relative to the working directory (--dir overrides)
  realtime_scheduling: optional       # a real cell: required
  speed_overrides_pct: [10, 50, 100]
  valve_test: {q_deg: [0, -10, 20, 0, 50, 0], open_s: 0.5}
  serve: true                         # runs under the line PLC: check requires its handshake
virtual_cell:
  replaces:
    # the drives' bus, served by the virtual cell on loopback (python-can-remote; nothing
    # leaves the machine): port 0 = an ephemeral port of this cell's own, printed and written
    # to virtual_cell.json; `deploy --virtual` asks the control port below for it
    arm: {bus: {interface: remote, channel: 'ws://127.0.0.1:0/', bitrate: 1000000}}
    valve: {host: 127.0.0.1, port: 15020}
  # the simulated devices' own settings (a role not named: its simulator's defaults)
  devices:
    valve: {scan_period_s: 0.004}       # the PLC: one scan per control period
  control_port: 15021
  start_q_deg: [0, -10, 20, 0, 50, 0]   # power-on pose, clear of the part
  # the simulated arm: 2 plant steps per control period (host time is shared); set-points
  # arrive with the host's jitter, so no acceleration feed-forward from their differences
  sim: {time_step_s: 0.002, options: {acceleration_feedforward: false}}
  line: {auto: false, part_interval_s: 0.5}
