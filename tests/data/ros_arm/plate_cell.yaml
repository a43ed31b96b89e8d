# The ROS-style test arm painting demo:plate; base pose from `spraystack place`.
cell: {name: ros-arm-plate-cell}
workpiece:
  mesh: demo:plate
  pose: {xyz: [0, 0, 0], rpy_deg: [0, 0, 0]}
  spray_side: [0, 0, 1]
robot:
  description: robot.yaml
  base_pose: {xyz: [0.1142, -0.5213, -0.1609], rpy_deg: [0, 0, 70.185]}
paint: {model: parabolic, radius_mm: 60, target_um: 50, tolerance_um: 10}
raster: {standoff_mm: 100, step_mm: 10, lead_mm: 80}
planner:
  ttoi: {method: aco, granularity: stroke, seed: 0, retract_mm: 50}
  ik: {angle_tol_deg: 1.0}
  timing: {control_period_s: 0.004}
# watchdog: this demo runs on ordinary (non real-time) hosts, where a cycle can start
# 20-40 ms late now and then (measured here); on a real-time kernel use 2 periods.
executor: {watchdog_periods: 10}
sim: {backend: drake-sim, meshcat: false}
