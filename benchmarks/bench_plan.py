"""`spraystack plan` on demo cells: cycle time rest-to-rest vs blended, side by side in one run,
with the gun-speed accuracy, the film, the peak joint torques and the plan time per stage.

Run: .venv/bin/python benchmarks/bench_plan.py [--cell sim_configs/hood.yaml ...] [--json]

Per cell the plan is made once, as `spraystack plan` makes it (blended transitions, both tour
orders compared); its joint path is then timed again rest-to-rest, without and with the jerk
filter (``transitions: rest_to_rest, jerk_time_s: 0`` is how plans were timed before issue 22),
and the film is predicted from each timed trajectory. Stage seconds are wall and CPU
(``time.process_time``) of that one plan; the load average is printed with them.

Targets (issue 22): demo hood cycle <= 82 s (92.0 s rest-to-rest before) with >= 99.9 % of the
painted area in 50 +- 10 µm, >= 99 % of painted samples within +-2 % of the target speed,
joint limits kept, collision-free; the whole hood plan <= 10 s of CPU (`/usr/bin/time` on
`spraystack plan`, which also counts the imports and the output files).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CELLS = ("hood", "plate", "compound")


def variants(cfg, result) -> dict:
    """The plan's joint path timed rest-to-rest (no jerk filter, as before; with it) and
    blended (as planned), with the film each one lays."""
    from stack.jobs.paths import check_coating
    from stack.jobs.plan import planned_spray_program
    from stack.motion.kinematics import swept_clearance
    from stack.motion.options import TimingOptions
    from stack.motion.timing import TimingCache, time_joint_path

    base = cfg.planner.timing.model_dump()
    modes = {
        name: TimingOptions.model_validate({**base, **change})
        for name, change in (
            ("rest_to_rest (before)", {"transitions": "rest_to_rest", "jerk_time_s": 0.0}),
            ("rest_to_rest", {"transitions": "rest_to_rest"}),
            ("blended", {"transitions": "blended"}),
        )
    }
    cache = TimingCache()
    out = {}
    model, path, jp = result.robot, result.gun_path, result.joint_path
    for name, opt in modes.items():
        t = time_joint_path(model, path, jp, opt, cache=cache)
        program = planned_spray_program(
            model, t.time_s, t.q, t.valve_events, t.valve_delays, (t.tcp_position_m, t.tcp_axis)
        )
        film = check_coating(result.paths, program)
        r = t.report
        clear = None
        if model.has_collision_environment:
            c = swept_clearance(model, t.time_s, t.q, required_m=cfg.planner.swept_clearance_m)
            clear = round(1e3 * c.min_clearance_m, 1) if c.min_clearance_m < 1e9 else None
        out[name] = {
            "cycle_time_s": round(r.cycle_time_s, 2),
            "spray_time_s": round(r.spray_time_s, 2),
            "transition_s": round(r.transitions["total_s"], 2),
            "transition_s_by_kind": {
                k: round(v["time_s"], 2) for k, v in r.transitions["by_kind"].items()
            },
            "rest_to_rest_fallbacks": r.transitions["rest_to_rest_fallbacks"],
            "speed_within_2pct": round(r.tool_speed_within_tol_fraction, 4),
            "slowed_strokes": len(r.speed_issues),
            "joint_limits_ok": r.joint_limits_ok,
            "peak_torque_fraction": [round(x, 3) for x in r.peak_torque_fraction],
            "max_jerk_rad_s3": [round(x) for x in r.max_jerk_rad_s3],
            "film_200_in_tol": round(film.samples.within_tolerance_fraction, 4),
            "film_area_in_tol": round(film.area.in_tolerance, 4) if film.area else None,
            "film_mean_min_max_um": [
                round(film.samples.mean, 1),
                round(film.samples.min, 1),
                round(film.samples.max, 1),
            ],  # fmt: skip
            "min_clearance_mm": clear,
        }
    return out


def bench(cell: Path) -> dict:
    from stack.jobs.plan import plan_cell
    from stack.scenario import load_scenario

    cfg = load_scenario(cell)
    load = os.getloadavg()
    w, c = time.perf_counter(), time.process_time()
    result = plan_cell(cfg)
    wall, cpu = time.perf_counter() - w, time.process_time() - c
    report = result.report()
    return {
        "cell": report["cell"]["name"],
        "strokes": report["strokes"],
        "poses": report["poses"],
        "load_average_1min": round(load[0], 2),
        "plan_cell_wall_s": round(wall, 2),
        "plan_cell_cpu_s": round(cpu, 2),
        "stages_wall_s": {k: round(v, 2) for k, v in report["seconds"].items() if "." not in k},
        "stages_cpu_s": report["seconds_cpu"],
        "ik_passes": report["ik_passes"],
        "orders": {k: v for k, v in report["ttoi"].items() if "cycle" in k or k == "order_used"},
        "replanned_strokes": report["replanned_strokes"],
        "joint_names": list(result.robot.joint_names),
        "timing": variants(cfg, result),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--cell", type=Path, action="append", help="cell YAML (default: hood, plate, compound)"
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    cells = args.cell or [ROOT / "sim_configs" / f"{c}.yaml" for c in CELLS]
    rows = [bench(c) for c in cells]
    if args.json:
        print(json.dumps(rows, indent=1))
        return
    for row in rows:
        print(
            f"\n{row['cell']}: {row['strokes']} strokes, {row['poses']} poses; plan_cell "
            f"{row['plan_cell_wall_s']} s wall, {row['plan_cell_cpu_s']} s CPU (load "
            f"{row['load_average_1min']})"
        )
        print("  stage        wall s   CPU s")
        for k, v in row["stages_wall_s"].items():
            print(f"  {k:<12} {v:>6.2f}  {row['stages_cpu_s'].get(k, 0.0):>6.2f}")
        print(f"  orders       {row['orders']}")
        head = ["cycle s", "spray s", "transit s", "v ±2 %", "area in tol", "200 in tol"]
        print("  " + " " * 22 + "".join(f"{h:>12}" for h in head))
        for name, t in row["timing"].items():
            keys = ("cycle_time_s", "spray_time_s", "transition_s", "speed_within_2pct")
            vals = [t[k] for k in keys] + [t["film_area_in_tol"], t["film_200_in_tol"]]
            print(f"  {name:<22}" + "".join(f"{v:>12}" for v in vals))
        for name, t in row["timing"].items():
            pairs = zip(row["joint_names"], t["peak_torque_fraction"], strict=True)
            torque = ", ".join(f"{j} {x:.2f}" for j, x in pairs)
            print(f"  {name:<22} transitions {t['transition_s_by_kind']}; torque {torque}")


if __name__ == "__main__":
    main()
