# Demo cell with the paint supply on a PLC: the car-hood demo part painted by paint6, the arm
# simulated in Drake, the spray valve and cell I/O on a PLC reached over Modbus/TCP: here the
# simulated PLC (drivers/sim_plc, the simulated: section below), started in this process on
# an ephemeral loopback port; drop simulated: and name a real PLC's host and port to run the
# same cell against it (--realtime). Register contract: docs/plc.md.
cell: {name: demo-hood-plc-cell}
workpiece:
  mesh: demo:hood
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
  timing: {control_period_s: 0.004}
# watchdog: this demo runs on ordinary (non real-time) hosts (see hood.yaml)
executor: {watchdog_periods: 10}
hardware:
  arm: {driver: drake-sim, meshcat: true}
  valve: &plc
    driver: modbus-plc
    host: 127.0.0.1
    port: 0                   # 0: the simulated PLC's ephemeral port (a real PLC: 502)
    device_id: 1
    # one request (default 0.1 s). Generous here: this lock-step demo runs on ordinary,
    # shared hosts where a loopback answer took over 100 ms under load (bench_modbus.py); simulated
    # time stands still while it waits
    timeout_s: 1.0
    max_snapshot_age_s: 0.04  # older feedback is a fault (real time: host clock)
    paint_pressure_min: 1.5   # bar
    post_purge_s: 0.5         # air on after the valve closed at the end of the program
    # watchdog_s: the PLC's heartbeat watchdog; default 3 control periods, at least 20 ms.
    # This lock-step demo runs it on the simulated clock; for --realtime on an ordinary host
    # (threads 20-45 ms late now and then) give it 0.15 s, or it trips mid-run.
    register_map:             # the default map (docs/plc.md) + the program handshake
      commands:
        valve_open:             {table: coil, address: 0}
        atomising_air_on:       {table: coil, address: 1}
        fan_air_on:             {table: coil, address: 2}
        program_active:         {table: coil, address: 4}
        flow_setpoint:          {table: holding_register, address: 0, type: uint16, scale: 10000, unit: fraction}
        atomising_air_setpoint: {table: holding_register, address: 1, type: uint16, scale: 10000, unit: fraction}
        fan_air_setpoint:       {table: holding_register, address: 2, type: uint16, scale: 10000, unit: fraction}
        heartbeat:              {table: holding_register, address: 3, type: uint16}
      feedback:
        valve_open:             {table: discrete_input, address: 0}
        estop_chain_closed:     {table: discrete_input, address: 1}
        door_closed:            {table: discrete_input, address: 2}
        plc_ready:              {table: discrete_input, address: 3}
        flow:                   {table: input_register, address: 0, type: float32, unit: fraction}
        paint_pressure:         {table: input_register, address: 2, type: uint16, scale: 100, unit: bar}
        fault_code:             {table: input_register, address: 3, type: uint16}
  io: *plc
# the PLC simulated in this process on the valve's transport (its own settings: docs/plc.md)
simulated:
  valve: {pressure_nominal_bar: 3.0, faults: []}
