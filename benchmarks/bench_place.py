"""`spraystack place` on this machine: wall and CPU seconds, and the share of the part reached.

    PYTHONPATH=. python benchmarks/bench_place.py            # orbit6 on the demo hood, ROS arm
    PYTHONPATH=. python benchmarks/bench_place.py --cases hood-orbit6

Cases: orbit6 on the demo hood (floor, wall, ceiling mounts allowed), the ROS-style test arm
(tests/data/ros_arm) on the demo plate, and on the demo hood with every mount and with the
floor only (no pose exists there).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
ROS = ROOT / "tests" / "data" / "ros_arm" / "robot.yaml"
CASES = {
    "hood-orbit6": ("hood.yaml", "orbit6", ["floor", "wall", "ceiling"]),
    "plate-ros_arm": ("plate.yaml", str(ROS), ["floor"]),
    "hood-ros_arm": ("hood.yaml", str(ROS), ["floor", "wall", "ceiling"]),
    "hood-ros_arm-floor": ("hood.yaml", str(ROS), ["floor"]),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="*", default=list(CASES), choices=list(CASES))
    ap.add_argument("--json", type=Path, help="also write the results here")
    args = ap.parse_args()
    from stack.jobs.place import place_robot
    from stack.scenario import parse_scenario

    results = {}
    for name in args.cases:
        cell, robot, mounts = CASES[name]
        data = yaml.safe_load((ROOT / "sim_configs" / cell).read_text())
        data["robot"]["description"] = robot
        data["robot"]["place"] = {"mounts": mounts}
        cfg = parse_scenario(data, name, ROOT / "sim_configs")
        wall, cpu = time.perf_counter(), time.process_time()
        r = place_robot(cfg)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        results[name] = {
            "found": r.found,
            "best": r.best.to_dict(),
            "checked_by": r.checked_by,
            "wall_s": round(wall, 1),
            "cpu_s": round(cpu, 1),
            "stages_s": {k: round(v, 1) for k, v in r.seconds.items()},
            "screened": r.screened,
            "message": r.message,
        }
        share = r.best.full_fraction if r.best.full_fraction is not None else r.best.fraction
        print(
            f"{name:20s} {'found' if r.found else 'none '} {100 * share:6.2f} % ({r.checked_by}) "
            f"wall {wall:5.1f} s, cpu {cpu:5.1f} s, {r.screened} base poses"
        )
        print(f"{'':20s} {r.message}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
