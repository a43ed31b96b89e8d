"""CAN arm in real time: 6 simulated CiA 402 drives, the executor streaming a program at a
fixed control rate through the canopen-402 driver, exactly as it would to real drives (the
drives, drivers/sim_cia402, run in a second process that serves the bus on loopback,
``python -m drivers.sim_cia402 --serve 127.0.0.1:0``, and the driver connects to it as the
stack does to the virtual cell, ``{interface: remote, channel: ws://127.0.0.1:PORT/}``; with
``--drives thread`` they are hosted in this process on the in-process virtual bus, on their
own thread, as ``spraystack run --realtime`` hosts a cell's ``simulated:`` drives).

Measured from the bus trace (host send / receive times on the run clock):
SYNC period error |period - nominal| p50 / p99 / max, TPDO age (master side), CPU time per
cycle of the master process and of the drives' process, and the highest rate that holds
(completed, p99 SYNC period error < 0.5 ms, p99 TPDO age <= 2 periods) on short sweeps.
The supervision is loosened (executor watchdog 50 periods, following error 0.2 rad, TPDO
age 100 cycles, drive SYNC watchdog 1 s) so a shared host's stalls are measured, not
stopped at. Then the transport itself (``--round-trips N`` at 250 Hz): SYNC -> all 12 TPDOs
of the six drives, from the SYNC's send to the last answer's receipt in the master process,
p50 / p99 / max.

The host's load average (``os.getloadavg``) is printed before and after: on a shared host
the figures are only as good as the machine was quiet.

Run: .venv/bin/python benchmarks/bench_can.py [--trajectory plan/trajectory.npz]
     [--drives process|thread] [--rates 250,500,1000,2000] [--sweep-s 10]
     [--round-trips 2500] [--json]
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
from drivers.sim_cia402.options import SimCia402Options  # noqa: E402
from stack.hal.executor import Executor, ExecutorOptions  # noqa: E402
from stack.hal.fake import FakeBackend, FakeOptions  # noqa: E402
from stack.hal.interfaces import CellBackend, DriverContext  # noqa: E402
from stack.hal.simulated import SimulationHost  # noqa: E402
from stack.motion.robot import builtin_robot_yaml, load_robot_description  # noqa: E402
from stack.motion.trajectory import TrajectoryFile, load_trajectory  # noqa: E402
from stack.scenario.hardware import device_model  # noqa: E402

PAINT6 = load_robot_description(builtin_robot_yaml("paint6"))
_groups = itertools.count(20)


def _load() -> str:
    return " / ".join(f"{x:.2f}" for x in os.getloadavg())


def start_drives(log_dir: Path, nodes: list[int], counts: list[int] | None = None):
    """``python -m drivers.sim_cia402 --serve 127.0.0.1:0`` in a second process; (process,
    bus options)."""
    ready = log_dir / "drives.ready"
    positions = [f"--positions={','.join(map(str, counts))}"] if counts else []
    proc = subprocess.Popen(
        [sys.executable, "-m", "drivers.sim_cia402", "--serve", "127.0.0.1:0",
         "--nodes", ",".join(map(str, nodes)), *positions, "--ready-file", str(ready),
         "--realtime"],
        cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=subprocess.DEVNULL,
    )  # fmt: skip
    deadline = time.monotonic() + 30
    while not ready.exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise SystemExit("the drive process did not start")
        time.sleep(0.05)
    return proc, json.loads(ready.read_text())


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


def arm_options(bus: dict, period: float):
    """The ``hardware.arm`` entry (with its ``driver:`` tag, as the scenario gives it)."""
    return device_model("canopen-402").model_validate(
        {
            "bus": {**bus, "bitrate": 1_000_000},
            "joints": joint_table(),
            "velocity_feedforward": period >= 0.004,
            "bus_load_max": 1.0,  # a host-side benchmark: rates beyond one 1 Mbit/s bus too
            "heartbeat_ms": 200,
            "sdo_timeout_s": 2.0,  # a shared host: configuration answers may be late
            # measure, do not supervise: the answers' age is the figure (a late answer on
            # this shared host would otherwise end the run at its first occurrence)
            "tpdo_max_age_cycles": 100,
            "sync_loss_timeout_ms": 1000,  # the drives' watchdog: host stalls of > 100 ms
        }
    )


def arm_backend(bus: dict, period: float, ctx: DriverContext):
    return CanOpen402Backend.create(arm_options(bus, period), ctx)


def run_once(traj: TrajectoryFile, drives: str, log_dir: Path) -> dict:
    period = traj.control_period_s
    ctx = DriverContext(
        robot=PAINT6,
        control_period_s=period,
        initial_q=traj.q[0],
        log_dir=log_dir,
        simulated_time=False,
    )
    proc = host = None
    if drives == "process":
        joints = arm_backend({"interface": "virtual", "channel": "-"}, period, ctx).joints
        counts = [j.to_counts(float(traj.q[0][k])) for k, j in enumerate(joints)]
        proc, bus = start_drives(log_dir, [j.node_id for j in joints], counts)
        arm = arm_backend(bus, period, ctx)
    else:
        bus = {"interface": "virtual", "channel": f"bench{next(_groups)}"}
        entry = arm_options(bus, period)
        arm = CanOpen402Backend.create(entry, ctx)
        host = SimulationHost({"arm": SimCia402Options(motion="follower")}, {"arm": entry}, ctx)
    fake = FakeBackend.create(FakeOptions(), ctx)
    cell = CellBackend({"arm": arm, "valve": fake, "io": fake})
    if host is not None:
        host.start(cell)  # real time: the drives on their own thread, the wall clock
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
        if host is not None:
            host.close()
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


def round_trips(n: int, log_dir: Path, period: float = 0.004) -> dict:
    """SYNC -> all TPDOs over the loopback bus to the drives' process, ``n`` SYNCs at
    ``1 / period`` (a SYNC waits for the last answer to the one before, up to 0.25 s):
    from the SYNC's send to the receipt of the last of the 12 TPDOs in this process."""
    from stack.hal.executor import _raise_priority, _restore_priority

    ctx = DriverContext(
        robot=PAINT6, control_period_s=period, initial_q=PAINT6.home, log_dir=log_dir,
        simulated_time=False,
    )  # fmt: skip
    joints = arm_backend({"interface": "virtual", "channel": "-"}, period, ctx).joints
    counts = [j.to_counts(float(PAINT6.home[k])) for k, j in enumerate(joints)]
    proc, bus = start_drives(log_dir, [j.node_id for j in joints], counts)
    arm = arm_backend(bus, period, ctx)
    fake = FakeBackend.create(FakeOptions(), ctx)
    cell = CellBackend({"arm": arm, "valve": fake, "io": fake})
    rtt, late = [], 0
    previous = None
    try:
        for step in (cell.configure, cell.activate):
            r = step()
            if not r:
                raise SystemExit(r.error)
        m = arm.master
        want = 2 * len(m.axes)  # TPDO1 (statusword, position) + TPDO2 (velocity)
        previous = _raise_priority()
        t0 = time.monotonic()
        due = t0
        for _ in range(n):
            t = time.monotonic() - t0
            m.pump(t)
            m.write(t, None, None)
            sent = time.perf_counter()
            m.sync(t)
            got = 0
            while got < want and time.perf_counter() - sent < 0.25:
                msg = m.bus.recv(0.0005)
                if msg is not None and (msg.arbitration_id & 0x780) in (0x180, 0x280):
                    got += 1
                    m._receive(msg)
            if got < want:
                late += 1
            else:
                rtt.append(time.perf_counter() - sent)
            due = max(due + period, time.monotonic())
            time.sleep(max(0.0, due - time.monotonic()))
    finally:
        if previous is not None:
            _restore_priority(previous)
        cell.close()
        proc.terminate()
        proc.wait(10)
    ms = 1e3 * np.array(rtt)
    return {
        "syncs": n,
        "answered": len(rtt),
        "unanswered_within_250_ms": late,
        "sync_to_all_tpdos_ms": {
            "p50": round(float(np.percentile(ms, 50)), 3),
            "p99": round(float(np.percentile(ms, 99)), 3),
            "max": round(float(ms.max()), 3),
        },
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--trajectory", type=Path, help="program (default: plan the hood)")
    parser.add_argument("--drives", choices=("process", "thread"), default="process")
    parser.add_argument("--rates", default="250,500,1000,2000")
    parser.add_argument("--sweep-s", type=float, default=10.0)
    parser.add_argument("--skip-program", action="store_true")
    parser.add_argument("--round-trips", type=int, default=2500, help="0: none")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    rows = []
    load_before = _load()
    print(f"load average {load_before} (1 / 5 / 15 min) at the start", file=sys.stderr)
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
        for rate in (int(r) for r in args.rates.split(",") if r):
            out = Path(tmp) / f"rate{rate}"
            out.mkdir()
            row = run_once(sweep(1.0 / rate, args.sweep_s), args.drives, out)
            row["holds"] = bool(
                row["completed"]
                and row["sync_period_error_ms"]["p99"] < 0.5
                and row["tpdo_age_ms"]["p99"] <= 2e3 / rate + 1e-6
            )
            rows.append({"run": f"sweep {args.sweep_s:g} s", **row})
        trips = None
        if args.round_trips and args.drives == "process":
            out = Path(tmp) / "round_trips"
            out.mkdir()
            trips = round_trips(args.round_trips, out)
    held = [r["rate_hz"] for r in rows if r.get("holds")]
    result = {
        "host": f"{os.cpu_count()} cores, python {sys.version.split()[0]}",
        "transport": "loopback (python-can-remote)" if args.drives == "process" else "in-process",
        "load_average": {"start": load_before, "end": _load()},
        "rows": rows,
        "round_trips_250_hz": trips,
        "highest_rate_that_holds_hz": max(held) if held else None,
        "goal": "p99 SYNC period error < 0.5 ms",
    }
    out_dir = ROOT / "benchmarks" / "out"
    out_dir.mkdir(exist_ok=True)
    (out_dir / "bench_can.json").write_text(json.dumps(result, indent=2) + "\n")
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(f"drives: {args.drives} ({result['transport']}); {result['host']}")
    print(
        "| run | rate | result | SYNC period error p50 / p99 / max (ms) | TPDO age p99 / max "
        "(ms), reads > 2 periods | CPU per cycle master / drives (ms) | bus load 1 Mbit/s |"
    )
    print("|---|---|---|---|---|---|---|")
    for row in rows:
        e, a, c = row["sync_period_error_ms"], row["tpdo_age_ms"], row["cpu_ms_per_cycle"]
        drives_cpu = "-" if c["drives_process"] is None else f"{c['drives_process']:.3f}"
        result_text = "ok" if row["completed"] else f"STOPPED {row['stop_reason']}"
        print(
            f"| {row['run']} | {row['rate_hz']} Hz | {result_text} | "
            f"{e['p50']:.3f} / {e['p99']:.3f} / {e['max']:.2f} | "
            f"{a['p99']:.2f} / {a['max']:.2f}, {a['reads_older_than_2_periods']} | "
            f"{c['master_process']:.3f} / {drives_cpu} | "
            f"{row['bus_load_worst_case_1mbit']:.0%} |"
        )
    if trips:
        r = trips["sync_to_all_tpdos_ms"]
        print(
            f"SYNC -> all 12 TPDOs at 250 Hz over {trips['answered']} of {trips['syncs']} SYNCs: "
            f"p50 {r['p50']:.3f} / p99 {r['p99']:.3f} / max {r['max']:.2f} ms "
            f"({trips['unanswered_within_250_ms']} not answered within 250 ms)"
        )
    print(f"highest rate that holds: {result['highest_rate_that_holds_hz']} Hz")
    la = result["load_average"]
    print(f"load average (1 / 5 / 15 min): {la['start']} at the start, {la['end']} at the end")


if __name__ == "__main__":
    main()
