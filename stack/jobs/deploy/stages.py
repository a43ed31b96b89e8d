"""The deploy stages (docs/deploy.md): ``check``, ``dry-run``, ``commission``, ``run``,
``serve``. Each writes into its directory of the deployment and records its outcome in the
manifest; each returns its exit code (:class:`~.outcome.Exit`)."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from stack.errors import SprayStackError
from stack.io import write_json_atomic
from stack.motion.programs import time_scaled, valve_test

from .checks import check
from .manifest import Deployment, utc_now
from .outcome import Exit, StageFailed, StepResult, first_failure
from .session import CellSession


def _finish(dep: Deployment, stage: str, started: str, steps: list[StepResult], out: Path,
            session: CellSession | None, extra: dict | None = None) -> int:  # fmt: skip
    """``<stage>.json`` in the stage's directory and the manifest's entry; the exit code."""
    code = first_failure(steps)
    entry = {
        "started_utc": started,
        "finished_utc": utc_now(),
        "ok": code == Exit.OK,
        "exit_code": int(code),
        "result": code.name,
        "dir": str(out),
        "steps": [s.to_json() for s in steps],
        **(extra or {}),
    }
    if session is not None:
        entry["drivers"] = session.report()
    write_json_atomic(out / f"{stage}.json", entry)
    dep.record(stage, entry)
    return int(code)


# ---------------------------------------------------------------------- check
def stage_check(dep: Deployment, printer=print) -> int:
    started = utc_now()
    items, facts = check(dep)
    for item in items:
        printer(item.line())
    bad = [i for i in items if not i.ok]
    printer(f"{len(items) - len(bad)}/{len(items)} checks passed" + ("" if not bad else
            f"; {len(bad)} to fix"))  # fmt: skip
    code = Exit.OK if not bad else Exit.CHECK_FAILED
    dep.record("check", {"started_utc": started, "finished_utc": utc_now(), "ok": not bad,
                         "exit_code": int(code), "items": [i.to_json() for i in items]},
               devices=facts)  # fmt: skip
    return int(code)


# ---------------------------------------------------------------------- run
def stage_run(dep: Deployment, printer=print) -> int:
    """Production: reduced-speed move to the start if the arm is not there, then the program
    with the valve; ``run.json`` in ``<dir>/run``."""
    started = utc_now()
    traj = dep.program()
    out = dep.stage_dir("run")
    steps: list[StepResult] = []
    session = CellSession(dep, traj, out)
    try:
        session.move_then_run(traj, out, steps, printer)
    finally:
        code = _finish(dep, "run", started, steps, out, session)
        session.close()
    return code


# ---------------------------------------------------------------------- commission
def stage_commission(dep: Deployment, confirm, printer=print) -> int:
    """Step by step, each after ``confirm(text) -> bool``: reduced-speed move to the start;
    the program with the valve locked shut at each speed override; a valve test at the safe
    pose."""
    started = utc_now()
    traj = dep.program()
    o = dep.opts
    out = dep.stage_dir("commission")
    steps: list[StepResult] = []
    declined: str | None = None
    session = CellSession(dep, traj, out)

    def step(text: str, fn) -> bool:
        nonlocal declined
        if declined is not None:
            return False
        if not confirm(text):
            declined = text
            printer(f"{text}: declined by the operator; commissioning stops here")
            return False
        r = fn()
        if r is None:
            printer(f"{text}: already there")
            return True
        steps.append(r)
        printer(r.line())
        return r.exit_code == Exit.OK

    def run_scaled(scaled, name: str, tag: str, pct: float) -> StepResult:
        r0 = session.move_to("back to start", traj.q[0], out / f"{tag}_to_start")
        if r0 is not None and r0.exit_code != Exit.OK:
            return r0
        r = session.execute(name, scaled, out / tag)
        r.extra["speed_override_pct"] = pct
        r.extra["duration_s"] = scaled.duration_s
        if r.summary is not None and r.summary.valve_commanded_open_s > 0:
            r.summary.faults.append("valve commanded open while locked")
            r.summary.completed = False
        return r

    try:
        ok = step(
            f"move to the start at ≤ {o.reduced_speed_mm_s:g} mm/s",
            lambda: session.move_to("move to start", traj.q[0], out / "move_to_start"),
        )
        for pct in o.speed_overrides_pct:
            if not ok:
                break
            scaled = time_scaled(traj, pct / 100.0, lock_valve=True)
            name = f"program {pct:g} % valve locked"
            ok = step(
                f"{name} ({scaled.duration_s:.1f} s)",
                lambda s=scaled, n=name, p=pct: run_scaled(s, n, f"program_{p:g}pct", p),
            )
        safe = np.radians(o.valve_test.q_deg) if o.valve_test.q_deg else traj.q[0]
        if ok:
            ok = step(
                "move to the valve-test pose",
                lambda: session.move_to("to valve-test pose", safe, out / "to_valve_test"),
            )
        if ok:
            test = valve_test(traj, safe, o.valve_test.open_s)
            ok = step(
                f"valve test: open {o.valve_test.open_s:g} s at the safe pose",
                lambda: session.execute("valve test", test, out / "valve_test"),
            )
    finally:
        extra = {"declined": declined, "speed_overrides_pct": o.speed_overrides_pct}
        code = _finish(dep, "commission", started, steps, out, session, extra)
        session.close()
    if declined is not None and code == Exit.OK:
        return int(Exit.INTERRUPTED)
    return code


# ---------------------------------------------------------------------- dry-run
def _virtual_alive(port: int) -> bool:
    from stack.jobs.virtual_cell.control import request

    try:
        request(port, "status", timeout_s=1.0)
        return True
    except (OSError, SprayStackError, ValueError):
        return False


def start_virtual_cell(config_path: Path, out: Path, port: int, timeout_s: float = 120.0):
    """``spraystack virtual-cell`` as a subprocess; returns it once its control port answers."""
    out.mkdir(parents=True, exist_ok=True)
    log = open(out / "virtual_cell.stdout", "w", encoding="utf-8")
    proc = subprocess.Popen(
        [sys.executable, "-m", "stack.cli", "virtual-cell", str(config_path), "--out", str(out)],
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            log.close()
            raise StageFailed(
                Exit.NOT_READY,
                "virtual cell exited at start: "
                + (out / "virtual_cell.stdout").read_text()[-300:].strip(),
            )
        if port and _virtual_alive(port):
            return proc
        time.sleep(0.2)
    proc.terminate()
    raise StageFailed(Exit.NOT_READY, f"virtual cell not answering on port {port}")


def stage_dry_run(dep: Deployment, printer=print) -> int:
    """The program on the virtual cell (started here unless one answers on its control port),
    then the film the virtual cell laid, the tracking and the valve timing against the plan."""
    from stack.jobs.virtual_cell.control import request

    dep = dep.as_virtual()
    started = utc_now()
    traj = dep.program()
    port = dep.cfg.virtual_cell.control_port
    out = dep.stage_dir("dry-run")
    proc = None
    if not _virtual_alive(port):
        printer(f"dry-run: starting the virtual cell (control port {port})")
        proc = start_virtual_cell(dep.config_path, out / "virtual_cell", port)
    steps: list[StepResult] = []
    comparison: dict = {}
    try:
        request(port, "film_reset")
        session = CellSession(dep, traj, out)
        try:
            r = session.move_then_run(traj, out, steps, printer)
            if r is not None:
                film = request(port, "film", path=str(out / "film_virtual.npz"))
                comparison = _compare(dep, traj, r, out / "film_virtual.npz", film)
        finally:
            code = _finish(dep, "dry-run", started, steps, out, session,
                           {"comparison": comparison})  # fmt: skip
            session.close()
    finally:
        if proc is not None:
            proc.terminate()
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
    for line in comparison.get("lines", []):
        printer(line)
    if code == Exit.OK and comparison.get("disagree"):
        printer("dry-run: FAILED: the virtual cell disagrees with the plan: "
                + "; ".join(comparison["disagree"]))  # fmt: skip
        code = int(Exit.MISMATCH)
        dep.update_stage("dry-run", exit_code=code, ok=False, result="MISMATCH")
    return int(code)


def _compare(dep: Deployment, traj, r: StepResult, film_path: Path, film_stats: dict) -> dict:
    """Film (virtual cell vs plan, at the same points), tracking and valve time."""
    from stack.jobs.paths import check_coating, plan_paths
    from stack.jobs.plan import planned_spray_program
    from stack.motion.robot import build_robot_model

    cfg = dep.cfg
    paths = plan_paths(cfg)
    model = build_robot_model(dep.robot(), base_pose=dep.base_pose(),
                              workpiece=paths.workpiece.mesh)  # fmt: skip
    program = planned_spray_program(
        model, traj.time_s, traj.q, traj.valve_events, traj.valve_delays
    )
    c = check_coating(paths, program)  # the plan's prediction at the virtual cell's points
    planned = np.concatenate([c.vertex_film_um, c.sample_film_um])
    got = np.load(film_path)["film_um"]
    out: dict = {"disagree": [], "lines": []}
    if got.shape != planned.shape:
        out["disagree"].append(f"film has {got.shape} points, the plan {planned.shape}")
        return out
    diff = got - planned
    tol = cfg.paint.tolerance_um
    # a point may differ by the paint's tolerance band (valve events reach the gun with the
    # link's latency), the film as a whole by a tenth of it
    film_ok = float(np.abs(diff).max()) <= tol and abs(float(diff.mean())) <= 0.1 * tol
    out["film_um"] = {"max_abs_difference": float(np.abs(diff).max()),
                      "mean_difference": float(diff.mean()), "limit": tol,
                      "mean_limit": 0.1 * tol,
                      "virtual": film_stats.get("samples"),
                      "planned_mean": float(planned.mean())}  # fmt: skip
    s = r.summary
    fe_max = float(max(s.max_following_error_rad)) if s.max_following_error_rad else 0.0
    fe = _rms_following_error(r.out / "execution_log.csv", traj.joint_names)
    fe_limit = math.radians(cfg.executor.following_error_deg) / 4
    valve_diff = abs(s.valve_reported_open_s - s.valve_planned_open_s)
    valve_limit = 2 * (traj.valve_delays.open_s + traj.valve_delays.close_s) + 0.05
    out["tracking"] = {"rms_following_error_rad": fe, "limit_rad": fe_limit,
                       "max_following_error_rad": fe_max}  # fmt: skip
    out["valve_open_s"] = {"planned": s.valve_planned_open_s, "reported": s.valve_reported_open_s,
                           "difference": valve_diff, "limit": valve_limit}  # fmt: skip
    if not film_ok:
        out["disagree"].append(f"film differs by up to {np.abs(diff).max():.1f} µm, "
                               f"{diff.mean():+.1f} µm on average (limits {tol:g} µm, "
                               f"{0.1 * tol:g} µm)")  # fmt: skip
    if fe > fe_limit:
        out["disagree"].append(
            f"RMS following error {fe * 1e3:.1f} mrad (limit {fe_limit * 1e3:.1f})"
        )
    if valve_diff > valve_limit:
        out["disagree"].append(f"valve open {s.valve_reported_open_s:.2f} s reported, "
                               f"{s.valve_planned_open_s:.2f} s planned")  # fmt: skip
    out["lines"] = [
        f"film          max |virtual − plan| {np.abs(diff).max():.2f} µm "
        f"(limit {tol:g} µm), mean {diff.mean():+.2f} µm (limit ±{0.1 * tol:g} µm)",
        f"tracking      RMS following error {fe * 1e3:.2f} mrad (limit {fe_limit * 1e3:.1f}), "
        f"max {fe_max * 1e3:.1f} mrad",
        f"valve         reported open {s.valve_reported_open_s:.2f} s, planned "
        f"{s.valve_planned_open_s:.2f} s",
    ]
    return out


def _rms_following_error(log_path: Path, joints) -> float:
    """Worst joint's RMS of |q_cmd(k-1) - q_meas(k)| over the program's cycles (the
    executor's own measure; its maximum is dominated by the host's hiccups)."""
    log = np.genfromtxt(log_path, delimiter=",", names=True, dtype=None, encoding="utf-8")
    run = log[log["phase"] == "run"]
    if run.size < 2:
        return 0.0
    worst = 0.0
    for name in joints:
        err = run[f"cmd_{name}"][:-1] - run[f"meas_{name}"][1:]
        worst = max(worst, float(np.sqrt(np.mean(err**2))))
    return worst


# ---------------------------------------------------------------------- serve
def stage_serve(dep: Deployment, printer=print, max_cycles: int | None = None,
                idle_timeout_s: float | None = None) -> int:  # fmt: skip
    """The line loop: wait for part present + a rising cycle start, move to the start, run
    the program, report cycle done + result code; after a fault wait for a rising operator
    reset, reset the drivers and go on. Ends on SIGINT / SIGTERM, after ``max_cycles`` or
    ``idle_timeout_s`` without a cycle start."""
    started = utc_now()
    traj = dep.program()
    out = dep.stage_dir("serve")
    session = CellSession(dep, traj, out)
    stop: list[str] = []
    previous = {s: signal.signal(s, lambda n, f: stop.append(signal.Signals(n).name))
                for s in (signal.SIGINT, signal.SIGTERM)}  # fmt: skip
    cycles: list[dict] = []
    code = Exit.OK
    try:
        line = session.line()
        missing = line.line_signals_missing() if line is not None else ["every line signal"]
        if missing:
            raise StageFailed(Exit.NOT_READY, "serve: the cell PLC does not map the line "
                              f"handshake's {', '.join(missing)} (docs/deploy.md)")  # fmt: skip

        def wait_for(pred, what: str) -> bool:
            t0 = time.monotonic()
            while not stop:
                if pred(line.line_inputs()):
                    return True
                if idle_timeout_s is not None and time.monotonic() - t0 > idle_timeout_s:
                    stop.append(f"no {what} for {idle_timeout_s:g} s")
                    return False
                time.sleep(0.01)
            return False

        line.line_report(cycle_done=False)
        faulted = False
        n = 0
        printer("serve: waiting for part present + cycle start")
        while not stop and (max_cycles is None or n < max_cycles):
            if faulted:
                printer("serve: FAULT: waiting for operator reset")
                if not wait_for(lambda v: not v.operator_reset, "operator reset low"):
                    break
                if not wait_for(lambda v: v.operator_reset, "operator reset"):
                    break
                why = session.recover()
                if why:
                    printer(f"serve: reset failed: {why}")
                    continue
                line.line_report(cycle_done=False, result_code=0)
                faulted = False
                printer("serve: reset; waiting for part present + cycle start")
            if not wait_for(lambda v: not v.cycle_start, "cycle start low"):
                break
            if not wait_for(lambda v: v.part_present and v.cycle_start, "cycle start"):
                break
            n += 1
            line.line_report(cycle_done=False)
            cdir = out / f"cycle_{n:04d}"
            cstep: list[StepResult] = []
            session.move_then_run(traj, cdir, cstep)
            result = first_failure(cstep)
            line.line_report(cycle_done=True, result_code=int(result))
            entry = {"cycle": n, "result_code": int(result), "result": result.name,
                     "dir": str(cdir), "steps": [s.to_json() for s in cstep]}  # fmt: skip
            cycles.append(entry)
            write_json_atomic(cdir / "cycle.json", entry)
            printer(
                f"serve: cycle {n}: {result.name} (result code {int(result)})"
                + ("" if result == Exit.OK else f": {cstep[-1].to_json()['stop_reason']}")
            )
            if result != Exit.OK:
                code = result
                faulted = True
        time.sleep(0.1)  # the last outputs reach the PLC before the link closes
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        ok_cycles = sum(1 for c in cycles if c["result_code"] == 0)
        entry = {
            "started_utc": started,
            "finished_utc": utc_now(),
            "ok": all(c["result_code"] == 0 for c in cycles),
            "exit_code": int(code),
            "result": code.name,
            "dir": str(out),
            "cycles_ok": ok_cycles,
            "cycles": cycles,
            "stopped_by": stop[0] if stop else "max cycles",
            "drivers": session.report(),
        }
        write_json_atomic(out / "serve.json", entry)
        dep.record("serve", entry)
        session.close()
    printer(f"serve: {len(cycles)} cycles, {ok_cycles} good; stopped by {entry['stopped_by']}")
    return int(code)
