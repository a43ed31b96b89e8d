# Demo cell: the demo:plate part painted by paint6 standing beside it.
cell: {name: demo-plate-cell}
workpiece:
  mesh: demo:plate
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
# watchdog: this demo runs on ordinary (non real-time) hosts, where a cycle can start
# 20-40 ms late now and then (benchmarks/bench_run.py, real-time jitter); on a real-time
# kernel use 2 periods.
executor: {watchdog_periods: 10}
sim: {backend: drake-sim, meshcat: true}
