"""Modbus/TCP on loopback against the simulated PLC in a process of its own (as a real PLC is
another machine): request round trip, the exchanges per second the I/O worker holds, and
the control loop's period error side by side in one run — without a PLC link, with the I/O
worker as a thread of the loop's process, with the I/O worker in a process of its own.

The loop is the executor's real-time schedule (cycle k due at t0 + k·T, sleep until due);
each cycle it reads the snapshot and its age, does ``--work-ms`` of interpreter work (an
executor cycle is not free: reading, checks, logging, a simulated plant) and sets the valve
command every 50 cycles. The three modes alternate in blocks so that a change of the host's
load (other processes) hits each the same; ``gc`` is frozen and disabled in the loop, as in
the executor's real-time section.

    python benchmarks/bench_modbus.py [--seconds 20] [--period-ms 4] [--work-ms 0.5]

``--realtime-runs N`` instead runs issue 19's acceptance: ``spraystack run --realtime`` of the
plate and the hood demo cells N times each, with the valve and cell I/O on the simulated PLC
in a process of its own (``python -m drivers.sim_plc``) at the default
``max_snapshot_age_s``, and reports per run whether it completed and whether the PLC showed a
fault after it (its fault code and watchdog trips once the stack closed)::

    python benchmarks/bench_modbus.py --realtime-runs 5 [--cells plate,hood] [--watchdog-s 0.15]
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from drivers.modbus_plc.link import Link, LinkOptions
from drivers.modbus_plc.process_worker import ProcessWorker
from drivers.modbus_plc.regmap import default_map
from drivers.modbus_plc.worker import IoWorker

MODES = ("no PLC link", "thread worker", "process worker")


def _ms(a) -> dict:
    a = np.asarray(a, float) * 1e3
    if not len(a):
        return {"n": 0}
    return {
        "n": int(len(a)),
        "p50": round(float(np.percentile(a, 50)), 4),
        "p99": round(float(np.percentile(a, 99)), 4),
        "max": round(float(a.max()), 4),
    }


def round_trip(link: Link, n: int) -> dict:
    m = default_map()
    out = {}
    for block in m.read_blocks():
        samples = []
        for _ in range(n):
            t0 = time.perf_counter()
            link.read_block(block)
            samples.append(time.perf_counter() - t0)
        out[f"read {block.table} x{block.count}"] = _ms(samples)
    hb = m.commands.heartbeat
    samples = []
    for i in range(n):
        t0 = time.perf_counter()
        link.write_point("heartbeat", hb, hb.encode(i % 65536))
        samples.append(time.perf_counter() - t0)
    out["write heartbeat register"] = _ms(samples)
    return out


def _busy(seconds: float, a: np.ndarray) -> None:
    """Interpreter work holding the GIL for about ``seconds`` (small numpy ops in Python)."""
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        a[:] = np.sin(a) + 1e-3


def control_loop(period_s: float, seconds: float, worker, work_s: float) -> dict:
    """The executor's real-time schedule; returns the per-cycle period errors and lateness."""
    n = int(seconds / period_s)
    starts = np.empty(n)
    ages = []
    scratch = np.zeros(6)
    gc.freeze()
    gc.disable()
    try:
        t0 = time.perf_counter()
        for k in range(n):
            due = t0 + k * period_s
            now = time.perf_counter()
            if now < due:
                time.sleep(due - now)
            starts[k] = time.perf_counter()
            if worker is not None:
                snap = worker.snapshot
                ages.append(starts[k] - snap.stamp)
                if k % 50 == 0:
                    worker.set_command("valve_open", (k // 50) % 2 == 1)
            if work_s > 0:
                _busy(work_s, scratch)
    finally:
        gc.enable()
        gc.unfreeze()
    periods = np.diff(starts)
    return {
        "error": np.abs(periods - period_s),
        "late": np.maximum(starts - (starts[0] + np.arange(n) * period_s), 0.0),
        "age": np.asarray(ages),
    }


def _worker(mode: str, port: int, period_s: float):
    regmap = default_map()
    opt = LinkOptions(port=port, timeout_s=1.0)
    if mode == "thread worker":
        link = Link(opt, regmap)
        link.connect()
        w = IoWorker(link, regmap, period_s)
        w.exchange(time.perf_counter())
        w.start()
        w.set_command("flow_setpoint", 0.5)
        return w, link
    w = ProcessWorker(opt, regmap, period_s)
    w.start()
    w.set_command("flow_setpoint", 0.5)
    return w, None


ROOT = Path(__file__).resolve().parents[1]


def _plc_cell(name: str, out: Path, watchdog_s: float) -> tuple[Path, dict]:
    """The demo cell ``name`` with hood_plc.yaml's PLC entry (no simulated: section: the PLC
    is another process) and its watchdog; (cell file, the valve entry)."""
    import yaml

    cell = yaml.safe_load((ROOT / "sim_configs" / f"{name}.yaml").read_text())
    plc = yaml.safe_load((ROOT / "sim_configs" / "hood_plc.yaml").read_text())["hardware"]
    cell.pop("sim", None)
    cell.pop("simulated", None)
    valve = {**plc["valve"], "watchdog_s": watchdog_s}
    cell["hardware"] = {"arm": {"driver": "drake-sim", "meshcat": False}, "valve": valve,
                        "io": valve}  # fmt: skip
    path = out / f"{name}_plc.yaml"
    path.write_text(yaml.safe_dump(cell, sort_keys=False))
    return path, valve


def realtime_runs(args) -> dict:
    """``spraystack run --realtime`` against a PLC in another process, N times per cell."""
    import yaml

    out = Path(args.out).with_suffix("") / "realtime_runs"
    out.mkdir(parents=True, exist_ok=True)
    result: dict = {"runs": {}, "watchdog_s": args.watchdog_s, "load_average": {}}
    result["load_average"]["before"] = os.getloadavg()
    for name in args.cells.split(","):
        path, _ = _plc_cell(name, out, args.watchdog_s)
        plan = out / f"{name}_plan"
        if not (plan / "trajectory.npz").is_file():
            subprocess.run([sys.executable, "-m", "stack.cli", "plan", str(path), "--out",
                            str(plan)], check=True, capture_output=True)  # fmt: skip
        rows = []
        for i in range(args.realtime_runs):
            server = subprocess.Popen(
                [sys.executable, "-m", "drivers.sim_plc", "--map", str(path), "--port", "0",
                 "--watchdog-s", str(args.watchdog_s), "--until-stdin-closes",
                 "--realtime-priority"],  # fmt: skip
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
            )  # fmt: skip
            port = json.loads(server.stdout.readline())["port"]
            cell = yaml.safe_load(path.read_text())
            for role in ("valve", "io"):
                cell["hardware"][role]["port"] = port
            run_cell = out / f"{name}_plc_{i}.yaml"
            run_cell.write_text(yaml.safe_dump(cell, sort_keys=False))
            load = os.getloadavg()[0]
            r = subprocess.run(
                [sys.executable, "-m", "stack.cli", "run", str(run_cell), "--realtime",
                 "--trajectory", str(plan), "--out", str(out / f"{name}_run_{i}"),
                 "--no-replay", "--json"],  # fmt: skip
                capture_output=True, text=True,
            )  # fmt: skip
            time.sleep(max(args.watchdog_s * 3, 0.5))  # after the stack closed: any trip?
            plc = json.loads(server.communicate(timeout=30)[0].splitlines()[-1])  # stdin closed
            report = json.loads(r.stdout) if r.stdout.strip().startswith("{") else {}
            m = (report.get("drivers") or {}).get("modbus-plc", {})
            rows.append({
                "completed": bool(report.get("completed")),
                "stop_reason": report.get("stop_reason") or (r.stderr.strip().splitlines()
                                                              or [""])[-1],
                "cycles": report.get("cycles"),
                "max_lateness_ms": (report.get("executor") or {}).get("max_lateness_ms"),
                "worker_exchanges_per_s": (m.get("worker") or {}).get("exchanges_per_s"),
                "round_trip_ms_run": m.get("round_trip_ms_run"),
                "plc_fault_code_after": plc["fault_code"],
                "plc_watchdog_trips_s": plc["watchdog_trips_s"],
                "plc_program_ends_s": plc["program_ends_s"],
                "load_average_1min_at_start": round(load, 2),
            })  # fmt: skip
            print(f"{name} run {i}: completed {rows[-1]['completed']} "
                  f"({rows[-1]['stop_reason']}), PLC fault code after {plc['fault_code']}, "
                  f"trips {plc['watchdog_trips_s']}, load {load:.1f}", flush=True)  # fmt: skip
        result["runs"][name] = rows
        ok = sum(r["completed"] and r["plc_fault_code_after"] == 0 and not r["plc_watchdog_trips_s"]
                 for r in rows)  # fmt: skip
        result[f"{name}_completed_without_plc_fault"] = f"{ok}/{len(rows)}"
    result["load_average"]["after"] = os.getloadavg()
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="loop time per mode")
    ap.add_argument("--block-s", type=float, default=2.0, help="alternating block length")
    ap.add_argument("--period-ms", type=float, default=4.0)
    ap.add_argument("--work-ms", type=float, default=0.5, help="loop work per cycle")
    ap.add_argument("--requests", type=int, default=2000)
    ap.add_argument("--out", default="benchmarks/out/bench_modbus.json")
    ap.add_argument("--realtime-runs", type=int, default=0, metavar="N",
                    help="run the demo cells in real time N times each instead")  # fmt: skip
    ap.add_argument("--cells", default="plate,hood")
    ap.add_argument("--watchdog-s", type=float, default=0.15, help="the PLC's, real-time runs")
    args = ap.parse_args()
    if args.realtime_runs:
        result = realtime_runs(args)
        print(json.dumps(result, indent=2))
        from stack.io import write_json_atomic

        write_json_atomic(Path(args.out).with_name("bench_modbus_realtime_runs.json"), result)
        return
    period, work = args.period_ms * 1e-3, args.work_ms * 1e-3
    load_before = os.getloadavg()
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "drivers.sim_plc",
            "--port",
            "0",
            "--watchdog-s",
            "2.0",
            "--period-s",
            str(period),
            "--until-stdin-closes",
            "--realtime-priority",
        ],  # fmt: skip
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        port = json.loads(server.stdout.readline())["port"]
        link = Link(LinkOptions(port=port, timeout_s=1.0), default_map())
        link.connect()
        result: dict = {
            "host": {"cpus": os.cpu_count(), "python": sys.version.split()[0]},
            "period_ms": args.period_ms,
            "work_ms_per_cycle": args.work_ms,
            "round_trip_ms": round_trip(link, args.requests),
        }
        link.close()
        runs: dict[str, list[dict]] = {m: [] for m in MODES}
        rates: dict[str, list[float]] = {m: [] for m in MODES[1:]}
        for _ in range(max(int(args.seconds / args.block_s), 1)):
            for mode in MODES:
                worker = own = None
                if mode != "no PLC link":
                    worker, own = _worker(mode, port, period)
                try:
                    runs[mode].append(control_loop(period, args.block_s, worker, work))
                finally:
                    if worker is not None:
                        worker.stop()
                        s = worker.stats
                        rates[mode].append(s.exchanges / max(s.stopped_at - s.started_at, 1e-9))
                    if own is not None:
                        own.close()
        table = {}
        for mode, blocks in runs.items():
            err = np.concatenate([b["error"] for b in blocks])
            late = np.concatenate([b["late"] for b in blocks])
            age = np.concatenate([b["age"] for b in blocks])
            table[mode] = {
                "cycles": int(len(err) + len(blocks)),
                "period_error_ms": _ms(err),
                "lateness_ms": _ms(late),
                "period_error_p99_ms_per_block": [
                    round(float(np.percentile(b["error"], 99) * 1e3), 3) for b in blocks
                ],  # fmt: skip
            }
            if len(age):
                table[mode]["snapshot_age_ms"] = _ms(age)
                table[mode]["worker_exchanges_per_s"] = round(float(np.mean(rates[mode])), 1)
        result["control_loop"] = table
        base = table["no PLC link"]["period_error_ms"]["p99"]
        result["adds_to_period_error_p99_ms"] = {
            m: round(table[m]["period_error_ms"]["p99"] - base, 4) for m in MODES[1:]
        }
        result["load_average"] = {"before": load_before, "after": os.getloadavg()}
    finally:
        server.stdin.close()
        server.wait(20)
    print(json.dumps(result, indent=2))
    print()
    print(f"| loop period error, {args.period_ms:g} ms period, {args.work_ms:g} ms work/cycle "
          "| p50 ms | p99 ms | max ms | late p99 ms |")  # fmt: skip
    print("|---|---|---|---|---|")
    for mode, row in result["control_loop"].items():
        e, late = row["period_error_ms"], row["lateness_ms"]
        print(f"| {mode} | {e['p50']:.3f} | {e['p99']:.3f} | {e['max']:.2f} | {late['p99']:.2f} |")
    print(f"load average before / after: {load_before} / {os.getloadavg()}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    from stack.io import write_json_atomic

    write_json_atomic(out, result)


if __name__ == "__main__":
    main()
