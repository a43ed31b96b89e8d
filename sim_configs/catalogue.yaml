# Demo part catalogue for `spraystack batch` (docs/batch.md): the three demo parts and three
# corpus parts (stack.surface.corpus) planned in one booth, and one broken file so the
# summary shows a failed row.
#   spraystack batch sim_configs/catalogue.yaml --out out/batch
name: demo-catalogue
# The cell template: every part is this cell with its own entry merged in. A file name
# (template: hood.yaml) works too; its paths are then relative to that file.
template:
  cell: {name: demo-booth}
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
  sim: {backend: drake-sim, meshcat: false}
parts:
  # the demo parts are sheets: painted from above only (auto would choose both faces)
  - {name: plate, mesh: "demo:plate", spray_side: [0, 0, 1]}
  - {name: hood, mesh: "demo:hood", spray_side: [0, 0, 1]}
  - name: compound
    mesh: demo:compound
    spray_side: [0, 0, 1]
    raster: {standoff_mm: 110}  # a per-part override: any cell section, merged in
  # corpus parts as a supplier sends them: files relative to this catalogue
  - {name: bracket, mesh: bracket_mm.obj, units: mm}
  # no units, no spray side: both chosen from the part (inches; its top and sides)
  - {name: machined-block, mesh: machined_block.obj}
  # standing on edge, faces along +-y: plans, but the arm cannot reach the gun speed
  # everywhere from this base pose, so the summary shows its film warning
  - {name: sheet-on-edge, mesh: on_edge_sheet.obj, units: mm}
  # deliberately broken: an export cut off after the vertices (a failed row, the batch goes on)
  - {name: bracket-truncated, mesh: bracket_truncated.obj, units: mm}
