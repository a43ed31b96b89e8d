"""Simulated commissioning run: real-time factor (as fast as possible) and executor
cycle-period jitter in real-time mode (p50 / p99).

Run: .venv/bin/python benchmarks/bench_run.py [--cell sim_configs/hood.yaml] [--json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from stack.cli.plan import load_cell
from stack.jobs.run import commission

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--cell", type=Path, default=ROOT / "sim_configs" / "hood.yaml")
    parser.add_argument("--skip-realtime", action="store_true")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    cfg = load_cell(args.cell)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        plan_dir = None
        for realtime in (False, True):
            if realtime and args.skip_realtime:
                continue
            out = Path(tmp) / ("rt" if realtime else "fast")
            result = commission(
                cfg, out, trajectory=plan_dir, realtime=realtime, replay=not realtime
            )
            plan_dir = plan_dir or out / "plan"
            r, e = result.report, result.report["executor"]
            rows.append(
                {
                    "mode": "realtime" if realtime else "as fast as possible",
                    "completed": r["completed"],
                    "stop_reason": r["stop_reason"],
                    "late_cycles": e["late_cycles"],
                    "max_lateness_ms": e["max_lateness_ms"] and round(e["max_lateness_ms"], 2),
                    "cycles": r["cycles"],
                    "sim_time_s": round(r["cycle_time_s"], 2),
                    "wall_s": round(r["wall_s"], 2),
                    "real_time_factor": round(r["real_time_factor"], 2),
                    "cycle_period_p50_ms": round(e["cycle_period_p50_ms"], 3),
                    "cycle_period_p99_ms": round(e["cycle_period_p99_ms"], 3),
                    "jitter_p99_ms": round(e["cycle_jitter_p99_ms"], 3),
                }
            )
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    for row in rows:
        print("  ".join(f"{k}={v}" for k, v in row.items()))


if __name__ == "__main__":
    main()
