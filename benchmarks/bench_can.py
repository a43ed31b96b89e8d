"""CAN arm in real time: 6 simulated CiA 402 drives, the executor streaming a program at a
fixed control rate through the canopen-402 driver, exactly as it would to real drives (no
``simulate:`` in the driver; the drives run in a second process over python-can's
``udp_multicast`` bus; with ``--drives thread`` they are the driver's own simulated drives
on the in-process virtual bus, on their thread).

Measured from the bus trace (host send / receive times on the run clock):
SYNC period error |period - nominal| p50 / p99 / max, TPDO age (master side), CPU time per
cycle of the master process and of the drives' process, and the highest rate that holds
(completed, p99 SYNC period error < 0.5 ms, p99 TPDO age <= 2 periods) on short sweeps.
The supervision is loosened (executor watchdog 50 periods, following error 0.2 rad, TPDO
age 100 cycles, drive SYNC watchdog 1 s) so a shared host's stalls are measured, not
stopped at.

Run: .venv/bin/python benchmarks/bench_can.py [--trajectory plan/trajectory.npz]
     [--drives process|thread] [--rates 250,500,1000,2000] [--sweep-s 10] [--json]
(without --trajectory the demo hood is planned first, ~20 s). Results also go to
benchmarks/out/bench_can.json.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import can
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from drivers.canopen402.backend import CanOpen402Backend  # noqa: E402
from drivers.canopen402.master import Cia402Master  # noqa: E402
from drivers.canopen402.options import CanOpen402Options  # noqa: E402
from stack.hal.executor import Executor, ExecutorOptions  # noqa: E402
from stack.hal.fake import FakeBackend, FakeOptions  # noqa: E402
from stack.hal.interfaces import CellBackend, DriverContext  # noqa: E402
from stack.motion.robot import builtin_robot_yaml, load_robot_description  # noqa: E402
from stack.motion.trajectory import TrajectoryFile, load_trajectory  # noqa: E402

PAINT6 = load_robot_description(builtin_robot_yaml("paint6"))
_groups = itertools.count(20)


def _port() -> int:
    return 40000 + (os.getpid() * 7 + next(_groups)) % 20000


def _proc_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def sweep(period_s: float, duration_s: float) -> TrajectoryFile:
    """Every joint on a slow cosine (valve shut): a program at any rate."""
    t = np.arange(int(round(duration_s / period_s)) + 1) * period_s
    w = 2 * np.pi / duration_s
    q = PAINT6.home + 0.1 * 0.5 * (1 - np.cos(w * t))[:, None] * np.ones(6)
    qd = 0.1 * 0.5 * w * np.sin(w * t)[:, None] * np.ones(6)
    valve = np.zeros(len(t), bool)
    return TrajectoryFile(PAINT6.robot_id, PAINT6.joint_names, period_s, t, q, qd, valve)


def joint_table() -> dict:
    return {
        name: {"node_id": k, "counts_per_rev": 2**20, "gear_ratio": 100, "zero_counts": 0}
        for k, name in enumerate(PAINT6.joint_names, start=1)
    }


def _load_figure_only(master: Cia402Master) -> None:
    master.compute_bus_load()


def run_once(traj: TrajectoryFile, drives: str, log_dir: Path) -> dict:
    period = traj.control_period_s
    table = joint_table()
    if drives == "process":
        # its own port: Linux hands a multicast datagram to every socket on the port
        channel = f"239.74.163.{next(_groups)}"
        bus = {"interface": "udp_multicast", "channel": channel, "port": _port()}
    else:
        bus = {"interface": "virtual", "channel": f"bench{next(_groups)}"}
    options = CanOpen402Options.model_validate(
        {
            "bus": {**bus, "bitrate": 1_000_000},
            "joints": table,
            "velocity_feedforward": period >= 0.004,
            "bus_load_max": 1.0,  # a host-side benchmark: rates beyond one 1 Mbit/s bus too
            "heartbeat_ms": 200,
            "sdo_timeout_s": 2.0,  # a shared host: configuration answers may be late
            # measure, do not supervise: the answers' age is the figure (a late answer on
            # this shared host would otherwise end the run at its first occurrence)
            "tpdo_max_age_cycles": 100,
            "sync_loss_timeout_ms": 1000,  # the drives' watchdog: host stalls of > 100 ms
            "simulate": None if drives == "process" else {"motion": "follower"},
        }
    )
    ctx = DriverContext(
        robot=PAINT6,
        control_period_s=period,
        initial_q=traj.q[0],
        log_dir=log_dir,
        simulated_time=False,
    )
    arm = CanOpen402Backend.create(options, ctx)
    proc = None
    if drives == "process":
        counts = [
            str(j.to_counts(float(traj.q[0][PAINT6.joint_names.index(j.name)]))) for j in arm.joints
        ]
        ready = log_dir / "drives.ready"
        proc = subprocess.Popen(
            [sys.executable, "-m", "drivers.canopen402.simdrive", "--interface", "udp_multicast",
             "--channel", bus["channel"], "--port", str(bus["port"]),
             "--nodes", ",".join(str(j.node_id) for j in arm.joints),
             f"--positions={','.join(counts)}", "--ready-file", str(ready), "--realtime"],
            cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
        )  # fmt: skip
        deadline = time.monotonic() + 30
        while not ready.exists():
            if proc.poll() is not None or time.monotonic() > deadline:
                raise SystemExit("the drive process did not start")
            time.sleep(0.05)
    fake = FakeBackend.create(FakeOptions(), ctx)
    cell = CellBackend({"arm": arm, "valve": fake, "io": fake})
    # The host is measured past what one 1 Mbit/s bus carries (the driver refuses that on a
    # real bus; the row reports the load): the bus-load check is off for this benchmark.
    check, Cia402Master.check_bus_load = Cia402Master.check_bus_load, _load_figure_only
    try:
        for step in (cell.configure, cell.activate):
            r = step()
            if not r:
                raise SystemExit(r.error)
        cpu0 = time.process_time()
        drive_cpu0 = _proc_cpu_s(proc.pid) if proc else 0.0
        # supervision loosened so a shared host's stalls are measured, not stopped at: the
        # rows count late cycles and old TPDOs; "holds" applies the strict criteria
        opt = ExecutorOptions(watchdog_periods=50, following_error_deg=11.5, enable_timeout_s=2.0)
        summary = Executor(cell, traj, opt, log_dir, realtime=True).run()
        cpu = time.process_time() - cpu0
        drive_cpu = _proc_cpu_s(proc.pid) - drive_cpu0 if proc else None
        report = arm.run_report()
        ages_ms = 1e3 * np.array(arm.master.age_samples)
    finally:
        Cia402Master.check_bus_load = check
        cell.close()
        if proc is not None:
            proc.terminate()
            proc.wait(10)
    frames = list(can.LogReader(str(log_dir / report["bus_trace"])))
    syncs = np.array([m.timestamp for m in frames if m.arbitration_id == 0x80 and not m.is_rx])
    error_ms = np.abs(np.diff(syncs) - period) * 1e3
    cycles = len(syncs)
    ages = [j["tpdo_age_max_s"] for j in report["joints"].values()]
    mean_ages = [j["tpdo_age_mean_s"] for j in report["joints"].values()]
    return {
        "rate_hz": round(1 / period),
        "drives": drives,
        "program_s": round(traj.duration_s, 2),
        "completed": summary.completed,
        "stop_reason": summary.stop_reason,
        "syncs": cycles,
        "sync_period_error_ms": {
            "p50": round(float(np.percentile(error_ms, 50)), 4),
            "p99": round(float(np.percentile(error_ms, 99)), 4),
            "max": round(float(error_ms.max()), 3),
        },
        "tpdo_age_ms": {  # oldest of the six at each read; 1 period = answered in time
            "mean": round(1e3 * float(np.mean(mean_ages)), 3),
            "p99": round(float(np.percentile(ages_ms, 99)), 3),
            "max": round(1e3 * max(ages), 3),
            "reads_older_than_2_periods": int(np.sum(ages_ms > 2e3 * period + 1e-6)),
        },
        "late_cycles": summary.late_cycles,
        "cpu_ms_per_cycle": {
            "master_process": round(1e3 * cpu / cycles, 3),
            "drives_process": None if drive_cpu is None else round(1e3 * drive_cpu / cycles, 3),
        },
        "bus_load_worst_case_1mbit": round(report["bus"]["load_worst_case"], 3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--trajectory", type=Path, help="program (default: plan the hood)")
    parser.add_argument("--drives", choices=("process", "thread"), default="process")
    parser.add_argument("--rates", default="250,500,1000,2000")
    parser.add_argument("--sweep-s", type=float, default=10.0)
    parser.add_argument("--skip-program", action="store_true")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        if not args.skip_program:
            if args.trajectory is None:
                from stack.cli.plan import load_cell
                from stack.jobs.plan import plan_cell

                cfg = load_cell(ROOT / "sim_configs" / "hood_can.yaml")
                traj = plan_cell(cfg).trajectory
            else:
                traj = load_trajectory(args.trajectory, robot=PAINT6)
            out = Path(tmp) / "program"
            out.mkdir()
            rows.append({"run": "hood program", **run_once(traj, args.drives, out)})
        for rate in (int(r) for r in args.rates.split(",")):
            out = Path(tmp) / f"rate{rate}"
            out.mkdir()
            row = run_once(sweep(1.0 / rate, args.sweep_s), args.drives, out)
            row["holds"] = bool(
                row["completed"]
                and row["sync_period_error_ms"]["p99"] < 0.5
                and row["tpdo_age_ms"]["p99"] <= 2e3 / rate + 1e-6
            )
            rows.append({"run": f"sweep {args.sweep_s:g} s", **row})
    held = [r["rate_hz"] for r in rows if r.get("holds")]
    result = {
        "host": f"{os.cpu_count()} cores, python {sys.version.split()[0]}",
        "rows": rows,
        "highest_rate_that_holds_hz": max(held) if held else None,
        "goal": "p99 SYNC period error < 0.5 ms",
    }
    out_dir = ROOT / "benchmarks" / "out"
    out_dir.mkdir(exist_ok=True)
    (out_dir / "bench_can.json").write_text(json.dumps(result, indent=2) + "\n")
    if args.json:
        print(json.dumps(result, indent=2))
        return
    for row in rows:
        e, a, c = row["sync_period_error_ms"], row["tpdo_age_ms"], row["cpu_ms_per_cycle"]
        print(
            f"{row['run']:>14} {row['rate_hz']:5d} Hz {row['drives']}: "
            f"{'ok' if row['completed'] else 'STOPPED ' + str(row['stop_reason'])}; SYNC period "
            f"error p50 {e['p50']:.3f} p99 {e['p99']:.3f} max {e['max']:.2f} ms; TPDO age "
            f"p99 {a['p99']:.2f} max {a['max']:.2f} ms ({a['reads_older_than_2_periods']} reads "
            f"> 2 periods); CPU/cycle master "
            f"{c['master_process']:.3f} ms drives {c['drives_process']} ms; "
            f"bus load on 1 Mbit/s {row['bus_load_worst_case_1mbit']:.0%}"
        )
    print(f"highest rate that holds: {result['highest_rate_that_holds_hz']} Hz")


if __name__ == "__main__":
    main()
