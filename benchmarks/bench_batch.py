"""`spraystack batch` against planning the same parts one after another, side by side.

A catalogue of demo parts and corpus parts (stack.surface.corpus, written as files a user
would bring) is planned twice, each from a cold start in its own process:

- serial: one Python process plans the parts in turn with the batch's own task function and
  writes them as the batch does (no Dask), the imports paid once: what a loop would do;
- batch: `spraystack batch CATALOGUE --out DIR --workers N` (a LocalCluster of N worker
  processes), end to end: CLI start, cluster start, planning, cluster stop.

Reported: wall time of each and the speed-up, the CLI and cluster start-up, the overhead
per part (the planning phase's wall x workers - the parts' import, plan and output time on
the workers, shared out per part: what a worker spends idle or waiting for the client),
the cores each run got (CPU seconds of its processes / wall) and the load average
(`os.getloadavg`). With the kernel's autogroup on, a busy machine shares CPU per session:
the batch's workers then split one session's share and the speed-up shows only on a quiet
machine (the cores-used row says what the run got).

Run: .venv/bin/python benchmarks/bench_batch.py [--workers 2] [--json]
Goal (issue 23): >= 1.6x with 2 workers on a 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
TEMPLATE = ROOT / "sim_configs" / "plate.yaml"

#: the catalogue, largest first (the client hands parts out in catalogue order: the long
#: ones first keep both workers busy to the end): (entry, corpus part it needs)
PARTS: list[tuple[dict, str | None]] = [
    ({"name": "hood", "mesh": "demo:hood"}, None),
    ({"name": "plate", "mesh": "demo:plate"}, None),
    ({"name": "sheet-on-edge", "mesh": "on_edge_sheet.stl", "units": "mm",
      "spray_side": "auto"}, "on_edge"),
    ({"name": "compound", "mesh": "demo:compound"}, None),
    ({"name": "plate-standoff-120", "mesh": "demo:plate", "raster": {"standoff_mm": 120}}, None),
    ({"name": "bracket", "mesh": "bracket_mm.stl", "units": "mm"}, "bracket"),
    ({"name": "bracket-turned", "mesh": "bracket_mm.stl", "units": "mm",
      "pose": {"xyz": [0, 0, 0], "rpy_deg": [0, 0, 90]}}, "bracket"),
    ({"name": "machined-block", "mesh": "machined_block.stl"}, "inch_block"),
    ({"name": "machined-block-thin", "mesh": "machined_block.stl",
      "paint": {"target_um": 35, "tolerance_um": 7}}, "inch_block"),
]  # fmt: skip


def write_catalogue(folder: Path) -> Path:
    from stack.surface.corpus import write_corpus

    write_corpus(folder, sorted({kind for _, kind in PARTS if kind}))
    path = folder / "catalogue.yaml"
    doc = {"name": "bench", "template": str(TEMPLATE), "parts": [e for e, _ in PARTS]}
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def serial(catalogue: str, out: str) -> None:
    """The reference: the batch's task function on each part in turn, in this process."""
    from stack.jobs.batch.run import BatchOptions, part_task, write_part
    from stack.jobs.batch.task import plan_part
    from stack.jobs.outdir import check_output_directory
    from stack.scenario.catalogue import load_catalogue

    t0 = time.perf_counter()
    cat = load_catalogue(catalogue)
    out_dir = check_output_directory(out, "batch")
    out_dir.mkdir(parents=True)
    options = BatchOptions()
    rows = []
    for part in cat.parts:
        task, payloads = part_task(part, part.input_sha256(options.hashed()), options)
        outcome = plan_part(task, payloads)
        if outcome.status == "planned":
            write_part(out_dir, outcome)
        plan_s = (outcome.report or {}).get("batch", {}).get("plan_seconds")
        rows.append({"part": part.name, "status": outcome.status, "plan_seconds": plan_s,
                     "task_seconds": outcome.seconds, "reason": outcome.reason})  # fmt: skip
    print(json.dumps({"rows": rows, "inner_wall_s": time.perf_counter() - t0}))


def timed(cmd: list[str]) -> dict:
    """Run ``cmd``: its wall time, the CPU time of it and every process it started and
    waited for, and the load average before and after."""
    import resource

    def cpu() -> float:
        r = resource.getrusage(resource.RUSAGE_CHILDREN)
        return r.ru_utime + r.ru_stime

    load0, cpu0, t0 = os.getloadavg()[0], cpu(), time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    return {"wall": wall, "cpu": cpu() - cpu0, "load": (load0, os.getloadavg()[0]), "res": res}


def worker_seconds(out: Path) -> dict[str, float]:
    """Sums over the planned parts' reports: import, plan and output seconds."""
    total = {"import": 0.0, "plan": 0.0, "output": 0.0}
    for report in out.glob("*/report.json"):
        b = json.loads(report.read_text())["batch"]
        for k in total:
            total[k] += b[f"{k}_seconds"]
    return total


def autogroup() -> str:
    try:
        on = Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1"
    except OSError:
        return "unknown"
    return "on" if on else "off"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", action="store_true")
    parser.add_argument(
        "--serial-run", nargs=2, metavar=("CATALOGUE", "OUT"), help=argparse.SUPPRESS
    )
    args = parser.parse_args()
    if args.serial_run:
        serial(*args.serial_run)
        return
    py = sys.executable
    with tempfile.TemporaryDirectory(prefix="bench-batch-") as tmp:
        tmp = Path(tmp)
        catalogue = write_catalogue(tmp / "parts")
        s = timed([py, __file__, "--serial-run", str(catalogue), str(tmp / "serial")])
        if s["res"].returncode != 0:
            sys.exit(f"serial run failed:\n{s['res'].stderr[-2000:]}")
        s_doc = json.loads(s["res"].stdout.strip().splitlines()[-1])
        s_sum = worker_seconds(tmp / "serial")
        b = timed(
            [py, "-m", "stack.cli", "batch", str(catalogue), "--out", str(tmp / "batch"),
             "--workers", str(args.workers), "--json"]
        )  # fmt: skip
        if b["res"].returncode not in (0, 1):
            sys.exit(f"batch run failed:\n{b['res'].stderr[-2000:]}")
        b_doc = json.loads(b["res"].stdout)
        b_sum = worker_seconds(tmp / "batch")
    n = len(s_doc["rows"])
    b_rows = {r["part"]: r for r in b_doc["parts"]}
    inner_s, inner_b = s_doc["inner_wall_s"], b_doc["wall_s"]
    # a part's share of the time the workers spent neither importing, planning nor writing
    over_s = (inner_s - sum(s_sum.values())) / n
    over_b = (inner_b * args.workers - sum(b_sum.values())) / n
    result = {
        "parts": n,
        "workers": args.workers,
        "cpus": os.cpu_count(),
        "autogroup": autogroup(),
        "serial_wall_s": round(s["wall"], 1),
        "batch_wall_s": round(b["wall"], 1),
        "speed_up": round(s["wall"] / b["wall"], 2),
        "speed_up_planning_phase": round(inner_s / inner_b, 2),
        "serial_cores_used": round(s["cpu"] / s["wall"], 2),
        "batch_cores_used": round(b["cpu"] / b["wall"], 2),
        "serial_seconds": {k: round(v, 1) for k, v in s_sum.items()},
        "batch_seconds": {k: round(v, 1) for k, v in b_sum.items()},
        "serial_planning_phase_s": round(inner_s, 1),
        "batch_planning_phase_s": round(inner_b, 1),
        "batch_cli_and_cluster_s": round(b["wall"] - inner_b, 1),
        "overhead_per_part_s": {"serial": round(over_s, 2), "batch": round(over_b, 2)},
        "load": {"serial": s["load"], "batch": b["load"]},
        "parts_per_hour_per_worker": round(3600 * n / (s_sum["plan"] + s_sum["output"]), 1),
        "rows": [
            {
                "part": r["part"],
                "status": r["status"],
                "serial_plan_s": r["plan_seconds"],
                "batch_status": b_rows[r["part"]]["status"],
                "batch_plan_s": b_rows[r["part"]]["plan_seconds"],
            }
            for r in s_doc["rows"]
        ],
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print("| part | serial: status, plan s | batch: status, plan s |")
    print("|---|---|---|")
    for r in result["rows"]:
        print(f"| {r['part']} | {r['status']}, {r['serial_plan_s'] or 0:.1f} | "
              f"{r['batch_status']}, {r['batch_plan_s'] or 0:.1f} |")  # fmt: skip
    ss, bs = s_sum, b_sum
    print()
    print(f"| {n} parts | serial (1 process) | batch ({args.workers} workers) |")
    print("|---|---|---|")
    print(f"| wall, end to end | {s['wall']:.1f} s | {b['wall']:.1f} s "
          f"(**{result['speed_up']:.2f}x**) |")  # fmt: skip
    print(f"| planning phase (no start-up) | {inner_s:.1f} s | {inner_b:.1f} s "
          f"({result['speed_up_planning_phase']:.2f}x) |")  # fmt: skip
    print(f"| CLI + cluster start and stop | | {result['batch_cli_and_cluster_s']:.1f} s |")
    print(f"| sum over parts: plan / outputs / imports | {ss['plan']:.1f} / {ss['output']:.1f} "
          f"/ {ss['import']:.1f} s | {bs['plan']:.1f} / {bs['output']:.1f} / "
          f"{bs['import']:.1f} s |")  # fmt: skip
    print(f"| overhead per part (not planning) | {over_s:.2f} s | {over_b:.2f} s |")
    print(f"| cores used (CPU s / wall s) | {result['serial_cores_used']:.2f} | "
          f"{result['batch_cores_used']:.2f} |")  # fmt: skip
    print(f"| load average (start, end) | {s['load'][0]:.2f}, {s['load'][1]:.2f} | "
          f"{b['load'][0]:.2f}, {b['load'][1]:.2f} |")  # fmt: skip
    print(f"\n{os.cpu_count()} CPUs, scheduler autogroup {result['autogroup']} (on: a busy "
          "machine shares CPU per session, so the workers split this session's share); "
          f"parts per hour per worker from the serial times: "
          f"{result['parts_per_hour_per_worker']}")  # fmt: skip


if __name__ == "__main__":
    main()
