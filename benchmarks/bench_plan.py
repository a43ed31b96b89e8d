"""`spraystack plan` end to end on a demo cell: per-stage seconds, IK poses/s, quality.

Run: .venv/bin/python benchmarks/bench_plan.py [--cell sim_configs/hood.yaml] [--json]
Targets (issue 5): demo hood planned in < 30 s; IK >= 800 poses/s with >= 99 % solved.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from stack.cli.plan import load_cell
from stack.jobs.plan import plan_cell

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--cell", type=Path, default=ROOT / "sim_configs" / "hood.yaml")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    cfg = load_cell(args.cell)
    t0 = time.perf_counter()
    result = plan_cell(cfg)
    wall = time.perf_counter() - t0
    report = result.report()
    row = {
        "cell": report["cell"]["name"],
        "wall_s": round(wall, 2),
        "stages_s": {k: v for k, v in report["seconds"].items() if "." not in k},
        "poses": report["poses"],
        "ik_poses_per_s": round(report["poses"] / report["seconds"]["ik"], 1),
        "ik_success_fraction": report["ik_success_fraction"],
        "tool_speed_within_2pct_fraction": report["tool_speed_within_2pct_fraction"],
        "cycle_time_s": report["cycle_time_s"],
        "thickness_um": report["thickness_um"],
    }
    if args.json:
        print(json.dumps(row, indent=2))
        return
    for key, value in row.items():
        print(f"{key:<32} {value}")


if __name__ == "__main__":
    main()
