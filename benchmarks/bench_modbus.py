"""Modbus/TCP on loopback against the simulated PLC: request round trip, the cycles per second
the I/O worker holds, and the control loop's period jitter with and without the worker.

The simulated PLC runs in a separate process (as a real PLC is another machine), so the
jitter figures show what the worker thread costs the control loop, not the server.

    PYTHONPATH=. python benchmarks/bench_modbus.py [--seconds 10] [--period-ms 4]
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
from drivers.modbus_plc.regmap import default_map
from drivers.modbus_plc.worker import IoWorker

_SERVER = """
import sys, time
from drivers.modbus_plc.plc_sim import PlcSimOptions, SimulatedPlc
from drivers.modbus_plc.regmap import default_map
plc = SimulatedPlc(default_map(), PlcSimOptions(watchdog_s=1.0))
host, port = plc.start()
print(port, flush=True)
sys.stdin.read()
plc.stop()
"""


def _ms(a) -> dict:
    a = np.asarray(a, float) * 1e3
    return {
        "n": int(len(a)),
        "p50": round(float(np.percentile(a, 50)), 4),
        "p99": round(float(np.percentile(a, 99)), 4),
        "max": round(float(a.max()), 4),
    }


def round_trip(link: Link, n: int) -> dict:
    m = link_map = default_map()
    out = {}
    for block in link_map.read_blocks():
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


def worker_rate(link: Link, period_s: float, seconds: float) -> dict:
    w = IoWorker(link, default_map(), period_s)
    w.start()
    time.sleep(seconds)
    w.stop()
    wall = w.stats.stopped_at - w.stats.started_at
    per_exchange = 2 + len(default_map().read_blocks()) - 1  # heartbeat + reads
    return {
        "period_ms": period_s * 1e3,
        "exchanges_per_s": round(w.stats.exchanges / wall, 1),
        "requests_per_exchange": per_exchange,
        "overruns": w.stats.overruns,
        "lost": w.lost,
    }


def control_loop(period_s: float, seconds: float, worker: IoWorker | None) -> dict:
    """An absolute-schedule loop (as the executor's real-time mode) that reads the snapshot
    and its age each cycle and sets the valve command every 50 cycles."""
    n = int(seconds / period_s)
    starts = np.empty(n)
    gc.collect()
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
                _ = starts[k] - snap.stamp
                if k % 50 == 0:
                    worker.set_command("valve_open", (k // 50) % 2 == 1)
    finally:
        gc.enable()
    periods = np.diff(starts)
    lateness = starts - (starts[0] + np.arange(n) * period_s)
    return {
        "cycles": n,
        "period_ms": _ms(periods),
        "jitter_ms": _ms(np.abs(periods - period_s)),
        "lateness_ms": _ms(np.maximum(lateness, 0)),
        "_jitter": np.abs(periods - period_s),
        "_periods": periods,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="jitter runs, each kind")
    ap.add_argument("--block-s", type=float, default=2.0, help="alternating block length")
    ap.add_argument("--period-ms", type=float, default=4.0)
    ap.add_argument("--requests", type=int, default=2000)
    ap.add_argument("--out", default="benchmarks/out/bench_modbus.json")
    args = ap.parse_args()
    period = args.period_ms * 1e-3
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    server = subprocess.Popen(
        [sys.executable, "-c", _SERVER], stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env
    )
    try:
        port = int(server.stdout.readline())
        link = Link(LinkOptions(host="127.0.0.1", port=port, timeout_s=1.0), default_map())
        link.connect()
        result = {
            "host": {"cpus": os.cpu_count(), "python": sys.version.split()[0]},
            "round_trip_ms": round_trip(link, args.requests),
            "worker_flat_out": worker_rate(link, 0.0, 3.0),
            "worker_at_period": worker_rate(link, period, 3.0),
        }
        # with / without the worker in alternating blocks, so a change of the host's load
        # (other processes on this machine) hits both the same
        blocks: dict[str, list[dict]] = {"without worker": [], "with worker": []}
        rounds = max(int(args.seconds / args.block_s), 1)
        rates = []
        for _ in range(rounds):
            for label in ("without worker", "with worker"):
                worker = None
                if label == "with worker":
                    worker = IoWorker(link, default_map(), period)
                    worker.start()
                try:
                    blocks[label].append(control_loop(period, args.block_s, worker))
                finally:
                    if worker is not None:
                        worker.stop()
                        s = worker.stats
                        rates.append(s.exchanges / (s.stopped_at - s.started_at))
        loops = {}
        for label, runs in blocks.items():
            jitter = np.concatenate([r.pop("_jitter") for r in runs])
            periods = np.concatenate([r.pop("_periods") for r in runs])
            loops[label] = {
                "blocks": len(runs),
                "cycles": int(sum(r["cycles"] for r in runs)),
                "period_ms": _ms(periods),
                "jitter_ms": _ms(jitter),
                "jitter_p99_ms_per_block": [r["jitter_ms"]["p99"] for r in runs],
            }
        loops["with worker"]["worker_exchanges_per_s"] = round(float(np.mean(rates)), 1)
        result["control_loop"] = loops
        result["worker_adds_to_jitter_p99_ms"] = round(
            loops["with worker"]["jitter_ms"]["p99"] - loops["without worker"]["jitter_ms"]["p99"],
            4,
        )
        result["load_average"] = os.getloadavg()
        link.close()
    finally:
        server.stdin.close()
        server.wait(10)
    text = json.dumps(result, indent=2)
    print(text)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    from stack.io import write_json_atomic

    write_json_atomic(out, result)


if __name__ == "__main__":
    main()
