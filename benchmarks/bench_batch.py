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

Run: .venv/bin/python benchmarks/bench_batch.py [--workers 2] [--rounds 2] [--json]
(--rounds: serial + batch pairs, run in ABBA order against the host's drift; means reported)
Goal (issue 23): >= 1.6x with 2 workers on a 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from statistics import mean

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
    """Run ``cmd``: its wall time, the CPU time of it and of every process under it, and
    the load average before and after. The CPU is sampled (psutil, every 50 ms, a
    process's last sample counts): the batch's workers are children of a forkserver, not
    of the command, so the kernel's per-child accounting would miss them."""
    import psutil

    load0, t0 = os.getloadavg()[0], time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    root, seen = psutil.Process(proc.pid), {}
    out: list[str] = []
    err: list[str] = []

    def drain(stream, into):  # the pipes must not fill up while we sample
        into.append(stream.read())

    readers = [
        threading.Thread(target=drain, args=(proc.stdout, out)),
        threading.Thread(target=drain, args=(proc.stderr, err)),
    ]
    for r in readers:
        r.start()
    while proc.poll() is None:
        try:
            procs = [root, *root.children(recursive=True)]
        except psutil.NoSuchProcess:
            procs = []
        for q in procs:
            try:
                c = q.cpu_times()
                seen[q.pid] = c.user + c.system
            except psutil.Error:
                pass
        time.sleep(0.05)
    wall = time.perf_counter() - t0
    for r in readers:
        r.join()
    res = subprocess.CompletedProcess(cmd, proc.returncode, "".join(out), "".join(err))
    return {"wall": wall, "cpu": sum(seen.values()), "load": (load0, os.getloadavg()[0]),
            "res": res}  # fmt: skip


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


def measured(r: dict, inner_s: float, rows: list[dict], out: Path) -> dict:
    """One run's figures: its timing, its planning phase, the parts' sums and rows."""
    plan_s = {row["part"]: row["plan_seconds"] for row in rows}
    status = {row["part"]: row["status"] for row in rows}
    return {**r, "inner": inner_s, "sums": worker_seconds(out), "plan_s": plan_s,
            "status": status}  # fmt: skip


def run_serial(py: str, catalogue: Path, out: Path) -> dict:
    r = timed([py, __file__, "--serial-run", str(catalogue), str(out)])
    if r["res"].returncode != 0:
        sys.exit(f"serial run failed:\n{r['res'].stderr[-2000:]}")
    doc = json.loads(r["res"].stdout.strip().splitlines()[-1])
    return measured(r, doc["inner_wall_s"], doc["rows"], out)


def run_batch(py: str, catalogue: Path, out: Path, workers: int) -> dict:
    r = timed(
        [py, "-m", "stack.cli", "batch", str(catalogue), "--out", str(out),
         "--workers", str(workers), "--json"]
    )  # fmt: skip
    if r["res"].returncode not in (0, 1):
        sys.exit(f"batch run failed:\n{r['res'].stderr[-2000:]}")
    doc = json.loads(r["res"].stdout)
    return measured(r, doc["wall_s"], doc["parts"], out)


def order(rounds: int) -> list[str]:
    """Serial and batch runs in ABBA order (S B B S S B ...): the host's speed drifts
    from minute to minute, and a drift that is linear in time then falls on both alike."""
    pairs = [("serial", "batch") if k % 2 == 0 else ("batch", "serial") for k in range(rounds)]
    return [kind for pair in pairs for kind in pair]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--rounds", type=int, default=2, help="serial + batch pairs, in ABBA order (default 2)"
    )
    parser.add_argument("--json", action="store_true")
    parser.add_argument(
        "--serial-run", nargs=2, metavar=("CATALOGUE", "OUT"), help=argparse.SUPPRESS
    )
    args = parser.parse_args()
    if args.serial_run:
        serial(*args.serial_run)
        return
    if args.rounds < 1:
        parser.error("--rounds: at least 1")
    py = sys.executable
    runs: dict[str, list[dict]] = {"serial": [], "batch": []}
    with tempfile.TemporaryDirectory(prefix="bench-batch-") as tmp:
        tmp = Path(tmp)
        catalogue = write_catalogue(tmp / "parts")
        for k, kind in enumerate(order(args.rounds)):
            out = tmp / f"{kind}-{k}"
            if kind == "serial":
                runs[kind].append(run_serial(py, catalogue, out))
            else:
                runs[kind].append(run_batch(py, catalogue, out, args.workers))
    S, B = runs["serial"], runs["batch"]
    n = len(S[0]["plan_s"])
    wall_s, wall_b = mean(r["wall"] for r in S), mean(r["wall"] for r in B)
    inner_s, inner_b = mean(r["inner"] for r in S), mean(r["inner"] for r in B)
    s_sum = {k: mean(r["sums"][k] for r in S) for k in S[0]["sums"]}
    b_sum = {k: mean(r["sums"][k] for r in B) for k in B[0]["sums"]}
    # a part's share of the time the workers spent neither importing, planning nor writing
    over_s = (inner_s - sum(s_sum.values())) / n
    over_b = (inner_b * args.workers - sum(b_sum.values())) / n
    result = {
        "parts": n,
        "workers": args.workers,
        "rounds": args.rounds,
        "cpus": os.cpu_count(),
        "autogroup": autogroup(),
        "serial_wall_s": [round(r["wall"], 1) for r in S],
        "batch_wall_s": [round(r["wall"], 1) for r in B],
        "speed_up": round(wall_s / wall_b, 2),  # of the mean walls
        "speed_up_per_round": [round(s["wall"] / b["wall"], 2) for s, b in zip(S, B, strict=True)],
        "speed_up_planning_phase": round(inner_s / inner_b, 2),
        "serial_cores_used": round(mean(r["cpu"] / r["wall"] for r in S), 2),
        "batch_cores_used": round(mean(r["cpu"] / r["wall"] for r in B), 2),
        "serial_seconds": {k: round(v, 1) for k, v in s_sum.items()},
        "batch_seconds": {k: round(v, 1) for k, v in b_sum.items()},
        "serial_planning_phase_s": round(inner_s, 1),
        "batch_planning_phase_s": round(inner_b, 1),
        "batch_cli_and_cluster_s": round(wall_b - inner_b, 1),
        "overhead_per_part_s": {"serial": round(over_s, 2), "batch": round(over_b, 2)},
        "load": {"serial": [r["load"] for r in S], "batch": [r["load"] for r in B]},
        "parts_per_hour_per_worker": round(3600 * n / (s_sum["plan"] + s_sum["output"]), 1),
        "rows": [
            {
                "part": part,
                "status": S[0]["status"][part],
                "serial_plan_s": round(mean(r["plan_s"][part] or 0 for r in S), 2),
                "batch_status": B[0]["status"][part],
                "batch_plan_s": round(mean(r["plan_s"][part] or 0 for r in B), 2),
            }
            for part in S[0]["plan_s"]
        ],
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(f"means over {args.rounds} round(s), run in the order {' '.join(order(args.rounds))}")
    print()
    print("| part | serial: status, plan s | batch: status, plan s |")
    print("|---|---|---|")
    for r in result["rows"]:
        print(f"| {r['part']} | {r['status']}, {r['serial_plan_s']:.1f} | "
              f"{r['batch_status']}, {r['batch_plan_s']:.1f} |")  # fmt: skip
    ss, bs = s_sum, b_sum
    walls = lambda runs: " / ".join(f"{r['wall']:.1f}" for r in runs)  # noqa: E731
    loads = lambda runs: " / ".join(f"{r['load'][0]:.2f}" for r in runs)  # noqa: E731
    print()
    print(f"| {n} parts | serial (1 process) | batch ({args.workers} workers) |")
    print("|---|---|---|")
    print(f"| wall, end to end (each run) | {walls(S)} s | {walls(B)} s |")
    per_round = ", ".join(f"{x:.2f}x" for x in result["speed_up_per_round"])
    print(f"| wall, mean | {wall_s:.1f} s | {wall_b:.1f} s (**{result['speed_up']:.2f}x**; "
          f"per round {per_round}) |")  # fmt: skip
    print(f"| planning phase (no start-up) | {inner_s:.1f} s | {inner_b:.1f} s "
          f"({result['speed_up_planning_phase']:.2f}x) |")  # fmt: skip
    print(f"| CLI + cluster start and stop | | {result['batch_cli_and_cluster_s']:.1f} s |")
    print(f"| sum over parts: plan / outputs / imports | {ss['plan']:.1f} / {ss['output']:.1f} "
          f"/ {ss['import']:.1f} s | {bs['plan']:.1f} / {bs['output']:.1f} / "
          f"{bs['import']:.1f} s |")  # fmt: skip
    print(f"| overhead per part (not planning) | {over_s:.2f} s | {over_b:.2f} s |")
    print(f"| cores used (CPU s / wall s) | {result['serial_cores_used']:.2f} | "
          f"{result['batch_cores_used']:.2f} |")  # fmt: skip
    print(f"| load average at each start | {loads(S)} | {loads(B)} |")
    print(f"\n{os.cpu_count()} CPUs, scheduler autogroup {result['autogroup']} (on: a busy "
          "machine shares CPU per session, so the workers split this session's share); "
          f"parts per hour per worker from the serial times: "
          f"{result['parts_per_hour_per_worker']}")  # fmt: skip


if __name__ == "__main__":
    main()
