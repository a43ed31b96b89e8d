"""`spraystack place` on this machine: wall and CPU seconds, whether `plan` accepts what place
found (checked again by planning the written base pose), and the robots' reach.

    PYTHONPATH=. python benchmarks/bench_place.py                 # every case
    PYTHONPATH=. python benchmarks/bench_place.py --cases hood-orbit6 --json out.json

Cases: orbit6 on the demo hood (floor, wall, ceiling mounts allowed), the ROS-style test arm
(tests/data/ros_arm) on the demo plate and on the demo hood (every mount; the floor only,
where no pose exists), and each robot shipped and made for the tests (paint6, orbit6, the
xArm6-like and iiwa-7-like arms of tests/robots_in_code.py) on a flat panel sized to it. For
each found pose the plan is run again on the written base pose (`plan agrees`: accepted, same
cycle time). ``reach``: the workspace the part can use (95th percentile of the base-to-TCP
distance with the gun aimed as the part needs it) and the arm stretched out (the earlier
figure).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
ROS = ROOT / "tests" / "data" / "ros_arm" / "robot.yaml"
DEMO_CASES = {
    "hood-orbit6": ("hood.yaml", "orbit6", ["floor", "wall", "ceiling"]),
    "plate-ros_arm": ("plate.yaml", str(ROS), ["floor"]),
    "hood-ros_arm": ("hood.yaml", str(ROS), ["floor", "wall", "ceiling"]),
    "hood-ros_arm-floor": ("hood.yaml", str(ROS), ["floor"]),
}
PANEL_CASES = {  # robot, panel (m), the cell's first base pose
    "panel-paint6": ("paint6", (0.8, 0.5), [-1.3, 0, -0.4]),
    "panel-orbit6": ("orbit6", (0.6, 0.4), [-0.9, 0, -0.3]),
    "panel-xarm6": ("xarm6", (0.4, 0.3), [-0.9, 0, 0]),
    "panel-iiwa7": ("iiwa7", (0.4, 0.3), [-1.0, 0, 0]),
}


def scenario(name: str, work: Path):
    from robots_in_code import iiwa7_like, panel_cell, xarm6_like

    from stack.scenario import load_scenario, parse_scenario

    if name in DEMO_CASES:
        cell, robot, mounts = DEMO_CASES[name]
        data = yaml.safe_load((ROOT / "sim_configs" / cell).read_text())
        data["robot"]["description"] = robot
        data["robot"]["place"] = {"mounts": mounts}
        return parse_scenario(data, name, ROOT / "sim_configs")
    robot, size, xyz = PANEL_CASES[name]
    made = {"xarm6": xarm6_like, "iiwa7": iiwa7_like}
    description = made[robot](work) if robot in made else robot
    base = f"{{xyz: {xyz}, rpy_deg: [0, 0, 0]}}"
    return load_scenario(panel_cell(work / name, description, base, size))


def main() -> None:
    cases = [*DEMO_CASES, *PANEL_CASES]
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="*", default=cases, choices=cases)
    ap.add_argument("--json", type=Path, help="also write the results here")
    args = ap.parse_args()
    from stack.errors import PlanningError
    from stack.jobs.place import place_robot, with_base_pose
    from stack.jobs.plan import plan_cell

    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.cases:
            cfg = scenario(name, Path(tmp))
            wall, cpu = time.perf_counter(), time.process_time()
            r = place_robot(cfg).search
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
            agrees = None
            if r.found:  # plan the written base pose again, apart from the search
                try:
                    again = plan_cell(with_base_pose(cfg, r.best.pose))
                    cycle = again.timed.report.cycle_time_s
                    agrees = abs(cycle - r.best.plan.cycle_time_s) < 1e-6
                except PlanningError:
                    agrees = False
            results[name] = {
                "found": r.found,
                "plan_agrees": agrees,
                "best": r.best.to_dict(),
                "reach_m": round(r.reach_m, 3),
                "longest_reach_m": round(r.longest_reach_m, 3),
                "checked_by": r.checked_by,
                "wall_s": round(wall, 1),
                "cpu_s": round(cpu, 1),
                "stages_s": {k: round(v, 1) for k, v in r.seconds.items()},
                "screened": r.screened,
                "message": r.message,
            }
            cycle = r.best.plan.cycle_time_s if r.found else None
            print(
                f"{name:20s} {'found' if r.found else 'none '} plan agrees {agrees!s:5s} "
                f"cycle {cycle or float('nan'):6.1f} s  reach {r.reach_m:.2f} m (stretched "
                f"{r.longest_reach_m:.2f} m)  wall {wall:5.1f} s, cpu {cpu:5.1f} s, "
                f"{r.screened} base poses"
            )
            print(f"{'':20s} {r.message}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
