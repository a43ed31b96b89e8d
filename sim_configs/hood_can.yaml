# Demo cell on CAN: the car hood painted by paint6 whose six axes are CiA 402 servo drives
# (cyclic synchronous position, 4 ms) on a CAN bus. Here the bus is python-can's in-process
# `virtual` bus and the drives on it are simulated CiA 402 drives (`simulated:`, the
# drivers/sim_cia402 plugin) moving the Drake-simulated arm; the spray valve and the cell I/O
# are the Drake cell's. On a real cell change `bus` (e.g. {interface: socketcan, channel:
# can0, bitrate: 1000000}), delete `simulated:` and set the joints' scaling to the real
# drives' (docs/can.md).
cell: {name: demo-hood-cell}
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
executor: {watchdog_periods: 10}
hardware:
  arm:
    driver: canopen-402
    bus: {interface: virtual, channel: spraystack-hood, bitrate: 1000000}
    # 20-bit encoders; gear ratios and zero offsets as a drive vendor's commissioning sheet
    # would give them (the signs are the direction each motor is mounted in)
    joints:
      joint_1: {node_id: 1, counts_per_rev: 1048576, gear_ratio: 120, sign: 1, zero_counts: 0}
      joint_2: {node_id: 2, counts_per_rev: 1048576, gear_ratio: 120, sign: -1, zero_counts: 0}
      joint_3: {node_id: 3, counts_per_rev: 1048576, gear_ratio: 100, sign: 1, zero_counts: 0}
      joint_4: {node_id: 4, counts_per_rev: 1048576, gear_ratio: 80, sign: 1, zero_counts: 0}
      joint_5: {node_id: 5, counts_per_rev: 1048576, gear_ratio: 80, sign: -1, zero_counts: 0}
      joint_6: {node_id: 6, counts_per_rev: 1048576, gear_ratio: 50, sign: 1, zero_counts: 0}
    velocity_feedforward: true
    heartbeat_ms: 100
  valve: &sim {driver: drake-sim, meshcat: true}
  io: *sim
# the devices `spraystack run` simulates on those transports: the arm's drives, moving the
# drake-sim plant of the valve / I/O driver
simulated:
  arm: {motion: plant}
