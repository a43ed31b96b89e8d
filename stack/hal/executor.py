"""Streaming executor: plays a trajectory through a HAL backend at its control period.

Each cycle: read arm / valve / cell I/O → check (E-stop and interlocks, device faults,
following error, joint limits, set-point jump, watchdog) → write the next set-point and
the valve command → ``backend.cycle``. Any failed check, Ctrl-C (SIGINT), SIGTERM or an error
from the backend ends in the same **safe stop**: valve closed first, motion ramped to a halt at the
joints' acceleration limits (or held), drives disabled (configurable), reason logged.

The loop runs on an absolute schedule (cycle k is due at t₀ + k·T), so it does not drift;
in real-time mode a cycle that starts more than ``watchdog_periods`` late is a fault.
Without real time it runs as fast as the backend steps (a simulator in lock-step).
"""

from __future__ import annotations

import contextlib
import gc
import json
import math
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from stack.errors import NotReady, SprayStackError
from stack.hal.interfaces import ArmState, Backend, Lifecycle, Result
from stack.hal.options import ExecutorOptions, StopMode
from stack.hal.protocols import ValveFailSafe
from stack.motion.programs import approach_path
from stack.motion.setpoints import PaintSetpoints
from stack.motion.trajectory import TrajectoryFile, check_trajectory


class PreflightError(NotReady):
    """The run was refused before the first cycle (nothing moved, valve untouched)."""


@dataclass
class RunSummary:
    completed: bool
    stop_reason: str | None
    cycles: int
    planned_cycles: int
    control_period_s: float
    duration_s: float  # trajectory time reached
    wall_s: float
    max_following_error_rad: list[float]
    valve_commanded_open_s: float
    valve_reported_open_s: float
    valve_planned_open_s: float
    faults: list[str] = field(default_factory=list)
    cycle_period_p50_ms: float | None = None
    cycle_period_p99_ms: float | None = None
    cycle_jitter_p99_ms: float | None = None
    stop_cycles: int = 0
    late_cycles: int = 0  # real time: cycles that started more than one period late
    max_lateness_ms: float | None = None
    final_valve_open: bool = False
    final_arm_enabled: bool = False

    def to_json(self) -> dict:
        return asdict(self)


class ExecutionLog:
    """Per-cycle CSV and a JSON-lines event log, each line flushed as it is written.

    Writing never raises into the control loop: the first failure (disk full, lost mount)
    is kept in ``error``, later writes are dropped, and the executor stops on it.
    """

    def __init__(self, directory: Path, joint_names: tuple[str, ...]):
        self.error: str | None = None
        directory.mkdir(parents=True, exist_ok=True)
        self.samples = open(directory / "execution_log.csv", "w", buffering=1, encoding="utf-8")
        self.events = open(directory / "events.jsonl", "w", buffering=1, encoding="utf-8")
        n = joint_names
        header = (
            ["time_s", "cycle", "phase"]
            + [f"cmd_{j}" for j in n]
            + [f"meas_{j}" for j in n]
            + ["valve_cmd", "valve_open"]
        )
        self.samples.write(",".join(header) + "\n")

    def sample(self, t, k, phase, q_cmd, q_meas, valve_cmd, valve_open) -> None:
        values = [f"{t:.6f}", str(k), phase]
        values += [f"{v:.7f}" for v in q_cmd] + [f"{v:.7f}" for v in q_meas]
        values += [str(int(valve_cmd)), str(int(valve_open))]
        self._write(self.samples, ",".join(values) + "\n")

    def event(self, t: float, kind: str, **data) -> None:
        line = json.dumps({"time_s": round(t, 6), "event": kind, **data}) + "\n"
        self._write(self.events, line)

    def _write(self, f, line: str) -> None:
        if self.error is not None:
            return
        try:
            f.write(line)
        except (OSError, ValueError) as exc:
            self.error = f"{type(exc).__name__}: {exc}"

    def close(self) -> None:
        for f in (self.samples, self.events):
            with contextlib.suppress(OSError):
                f.close()


def _raise_priority():
    """Real-time scheduling (SCHED_FIFO) for the control loop where the OS allows it."""
    try:
        previous = (os.sched_getscheduler(0), os.sched_getparam(0))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
        return previous
    except (AttributeError, OSError):
        return None


def _restore_priority(previous) -> None:
    if previous is not None:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, previous[0], previous[1])


class _Interrupt:
    """Turns SIGINT (Ctrl-C) and SIGTERM (a service manager stopping us) into a flag the
    loop polls (only in the main thread); the name of the signal is the stop reason."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.raised: str | None = None
        self._previous: dict = {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        self.raised = self.raised or signal.Signals(signum).name

    def __exit__(self, *exc):
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)


@dataclass(frozen=True)
class Clock:
    """The executor's time source: a monotonic ``now()`` in seconds and a ``sleep``.

    Injected so the schedule and watchdog can be tested on a host that is not real-time.
    """

    now: Callable[[], float] = time.perf_counter
    sleep: Callable[[float], None] = time.sleep


@dataclass(frozen=True)
class _Step:
    """What one cycle commands."""

    phase: str  # "approach" or "run"
    q: np.ndarray
    qd: np.ndarray
    valve_open: bool
    sample: int | None  # trajectory sample index (None on the approach)
    flow: float | None = None  # a valve opening whose stroke's planned flow is this


@dataclass
class _CycleState:
    """What the loop carries from cycle to cycle, and what the summary reports."""

    max_err: np.ndarray
    wall0: float
    last_vel: np.ndarray
    last_cmd: np.ndarray | None = None
    faults: list[str] = field(default_factory=list)
    stop_reason: str | None = None
    starts: list[float] = field(default_factory=list)
    cmd_open_s: float = 0.0
    rep_open_s: float = 0.0
    samples_done: int = 0
    valve_cmd: bool = False
    valve_changed_t: float = 0.0
    late_cycles: int = 0
    max_late: float = 0.0
    stop_cycles: int = 0

    @classmethod
    def start(cls, n_joints: int, wall0: float) -> _CycleState:
        return cls(max_err=np.zeros(n_joints), wall0=wall0, last_vel=np.zeros(n_joints))


class _RealtimeSection:
    """In real time: SCHED_FIFO where allowed and no collector pauses inside the loop (its
    garbage is freed by reference counting; the collector runs again afterwards). Nothing
    is collected on the way in: a full collection here held the interpreter for ~40 ms
    right before the first cycles, with the drivers' I/O already running (issue 19); what
    exists is frozen instead (``gc.freeze`` moves it out of the collector's sight at no
    cost). Collect before the cell is configured, if at all."""

    def __init__(self, realtime: bool):
        self.realtime = realtime
        self._policy = None
        self._gc_was_enabled = gc.isenabled()

    def __enter__(self):
        if self.realtime:
            self._policy = _raise_priority()
            gc.freeze()
            gc.disable()
        return self

    def __exit__(self, *exc):
        if self.realtime:
            gc.unfreeze()
            if self._gc_was_enabled:
                gc.enable()
            _restore_priority(self._policy)


def _confirmed_closed(valve) -> bool:
    """Closed as the valve's own feedback says, the close taken, and that feedback valid (a
    faulted link's last reading is not a confirmation)."""
    return not valve.open and not valve.commanded_open and valve.fault is None


class Executor:
    def __init__(
        self,
        backend: Backend,
        trajectory: TrajectoryFile,
        options: ExecutorOptions | None = None,
        log_dir: str | Path | None = None,
        clock: Clock | None = None,
        approach_check: Callable[[np.ndarray], str | None] | None = None,
        realtime: bool = False,
        approach: bool | None = None,
    ):
        """``approach_check``: given the approach path (K, n), a reason to refuse it (e.g. a
        collision the planner would have caught), or None. Without it the approach is only
        checked against the joint limits."""
        if backend.arm is None or backend.valve is None or backend.io is None:
            raise SprayStackError(f"backend {backend.name}: needs an arm, a valve and cell I/O")
        self.backend = backend
        self.traj = trajectory
        self.opt = options or ExecutorOptions()
        self.realtime = realtime
        self.approach = self.opt.approach if approach is None else approach
        delays = trajectory.valve_delays  # what the program was planned for
        self.valve_confirm_timeout_s = self.opt.valve_confirm_timeout_s(
            delays.open_s, delays.close_s
        )
        self.valve_close_timeout_s = self.opt.valve_close_timeout_s(delays.close_s)
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.log: ExecutionLog | None = None
        self.clock = clock or Clock()
        self.approach_check = approach_check
        self.started = False  # preflight passed and the drives were enabled
        self._t = 0.0
        self._stop_due = 0.0
        # the plan's paint and air set-points; the stroke of each valve opening, in order
        self.setpoints = PaintSetpoints.of(trajectory.planning.get("paint_setpoints"))
        self._strokes = [e.stroke for e in sorted(trajectory.valve_events, key=lambda e: e.time_s)
                         if e.open]  # fmt: skip
        self._first_stroke = self._strokes[0] if self._strokes else None
        self._flow: float | None = None

    # ------------------------------------------------------------------ preflight
    def preflight(self) -> np.ndarray | None:
        """Refuse to start unless the backend is healthy and the trajectory is for it.

        Returns an approach path (K, n) to the first sample when the user allowed one.
        """
        be, traj, opt = self.backend, self.traj, self.opt
        arm = be.arm
        if opt.check_robot and be.robot_id:
            planned = traj.robot.to_dict()
            if planned != be.robot_id:
                raise PreflightError(
                    f"trajectory was planned for robot {planned['name']} "
                    f"(urdf {planned['urdf_sha256'][:12]}), backend {be.name} has "
                    f"{be.robot_id.get('name')} (urdf {str(be.robot_id.get('urdf_sha256'))[:12]})"
                )
        if (
            opt.check_robot
            and be.cell_id
            and traj.cell.get("name")
            not in (
                None,
                be.cell_id.get("name"),
            )
        ):
            raise PreflightError(
                f"trajectory was planned for cell {traj.cell.get('name')!r}, "
                f"backend runs cell {be.cell_id.get('name')!r}"
            )
        if tuple(traj.joint_names) != tuple(arm.joint_names):
            raise PreflightError(
                f"trajectory joints {list(traj.joint_names)} != arm joints {list(arm.joint_names)}"
            )
        try:  # the file's own consistency and the arm's velocity limits: loader's check
            check_trajectory(traj, arm.limits.velocity, jump_factor=opt.setpoint_jump_factor)
        except SprayStackError as exc:
            raise PreflightError(str(exc)) from None
        if be.state is not Lifecycle.ACTIVE:
            raise PreflightError(f"backend {be.name} is {be.state}, not active")
        problem = be.io.read(0.0, traj.control_period_s).interlock_problem()
        if problem:
            raise PreflightError(f"cell not ready: {problem}")
        state = arm.read(0.0, traj.control_period_s)
        if state.fault:
            raise PreflightError(f"arm fault: {state.fault}")
        valve = be.valve.read(0.0, traj.control_period_s)
        if valve.fault:
            raise PreflightError(f"valve fault: {valve.fault}")
        if valve.open or valve.commanded_open:
            raise PreflightError("spray valve is open before the start")
        lim = arm.limits
        m = opt.limit_margin_rad
        bad = np.flatnonzero((traj.q < lim.lower - m) | (traj.q > lim.upper + m))
        if len(bad):
            k, j = np.unravel_index(bad[0], traj.q.shape)
            raise PreflightError(
                f"trajectory sample {k} (t = {traj.time_s[k]:.3f} s) puts "
                f"{traj.joint_names[j]} at {math.degrees(traj.q[k, j]):.2f} deg, outside its limits"
            )
        gap = np.abs(state.positions - traj.q[0])
        if gap.max() <= opt.start_tolerance_rad:
            return None
        worst = int(gap.argmax())
        if not self.approach:
            raise PreflightError(
                f"robot is {math.degrees(gap[worst]):.2f} deg from the trajectory start on "
                f"{arm.joint_names[worst]} (tolerance "
                f"{math.degrees(opt.start_tolerance_rad):.2f} deg); move it there or allow "
                "the slow approach"
            )
        path = self._approach_path(state.positions, traj.q[0])
        problem = self.approach_check(path) if self.approach_check else None
        if problem:
            raise PreflightError(f"approach to the trajectory start refused: {problem}")
        return path

    def _command_setpoints(self) -> str | None:
        """The program's paint and air set-points to the valve before anything moves (the
        valve driver writes them before the first open); why not, or None."""
        sp = self.setpoints
        if sp.empty:
            return None
        r = self.backend.valve.set_flow(
            flow=sp.flow_for(self._first_stroke), atomising_air=sp.atomising_air, fan_air=sp.fan_air
        )
        if not r:
            return f"paint set-points not taken: {r.error}"
        self._flow = sp.flow_for(self._first_stroke)
        self._event("setpoints", flow=self._flow, atomising_air=sp.atomising_air,
                    fan_air=sp.fan_air)  # fmt: skip
        return None

    def _approach_path(self, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The cosine joint move at a fraction of the velocity limits (stack.motion.programs)."""
        speed = self.opt.approach_speed_fraction * self.backend.arm.limits.velocity
        return approach_path(start, goal, speed, self.traj.control_period_s)

    # ------------------------------------------------------------------ run
    def run(self) -> RunSummary:
        """Pre-flight, enable, stream every sample (one cycle each), finish or safe-stop."""
        traj, clock = self.traj, self.clock
        dt = traj.control_period_s
        try:
            self.log = ExecutionLog(self.log_dir, traj.joint_names) if self.log_dir else None
        except OSError as exc:
            raise PreflightError(
                f"cannot write the execution log in {self.log_dir}: {exc}"
            ) from exc
        st = _CycleState.start(len(traj.joint_names), clock.now())
        try:
            approach = self.preflight()
        except PreflightError as exc:
            self._event("refused", reason=str(exc))
            self._close_log()
            raise
        problem = self._command_setpoints() or self._enable_drives()
        if problem:
            self._event("refused", reason=problem)
            self._close_log()
            raise PreflightError(problem)
        self.started = True
        self._event("start", samples=len(traj.time_s), period_s=dt, realtime=self.realtime)
        program = self._program(approach)
        with _RealtimeSection(self.realtime), _Interrupt() as interrupt:
            try:
                schedule_t0 = clock.now()
                for cycle, step in enumerate(program):
                    st.stop_reason = self._cycle(st, cycle, step, schedule_t0, interrupt)
                    if st.stop_reason is not None:
                        break
                if st.stop_reason is None:
                    st.stop_reason = self._finish(st.last_cmd)
            except Exception as exc:  # a bug or a backend that raised: still stop safely
                st.stop_reason = f"executor error: {type(exc).__name__}: {exc}"
            except BaseException as exc:  # SystemExit and the like: stop safely, then go on
                st.stop_reason = f"executor interrupted: {type(exc).__name__}"
                raise
            finally:
                if st.stop_reason is not None:
                    st.faults.append(st.stop_reason)
                    self._event("fault", reason=st.stop_reason)
                    st.stop_cycles = self._safe_stop(st.stop_reason, st.last_cmd, st.last_vel)
        summary = self._summary(st)
        self._event("summary", **{k: v for k, v in summary.to_json().items() if k != "faults"})
        self._close_log()
        return summary

    def _program(self, approach: np.ndarray | None) -> list[_Step]:
        """What each cycle commands: the approach move (if any), then every sample."""
        traj, n = self.traj, len(self.traj.joint_names)
        steps = (
            []
            if approach is None
            else [_Step("approach", q, np.zeros(n), False, None) for q in approach]
        )
        # valve commands go out early by the link latency the valve driver measured (whole
        # periods), never before the first sample: the paint lands when it was planned to
        lead = int(round(self.backend.valve.command_lead_s / traj.control_period_s))
        valve = traj.valve_open.copy()
        if lead > 0:
            valve[:-lead] = traj.valve_open[lead:]
            valve[-lead:] = traj.valve_open[-1]
            valve[0] = traj.valve_open[0]
        steps += [
            _Step("run", traj.q[k], traj.qd[k], bool(valve[k]), k) for k in range(len(traj.time_s))
        ]
        if self.setpoints.stroke_flow:  # the planned flow of each opening's stroke
            rising = [
                i for i, s in enumerate(steps) if s.valve_open and not steps[i - 1].valve_open
            ]
            for i, stroke in zip(rising, self._strokes, strict=False):
                steps[i] = replace(steps[i], flow=self.setpoints.flow_for(stroke))
        return steps

    def _cycle(self, st: _CycleState, cycle: int, step: _Step, t0: float, interrupt) -> str | None:
        """One control cycle: schedule and watchdog, read, check, write, backend cycle, log.
        Returns a stop reason, or None to go on."""
        opt, be, clock = self.opt, self.backend, self.clock
        dt = self.traj.control_period_s
        self._t = cycle * dt
        due = t0 + cycle * dt
        now = clock.now()
        if self.realtime:
            if now < due:
                clock.sleep(due - now)
                now = clock.now()
            late = now - due
            st.max_late = max(st.max_late, late)
            st.late_cycles += late > dt
            if late > opt.watchdog_periods * dt:
                return f"watchdog: cycle {cycle} started {late * 1e3:.1f} ms late"
        st.starts.append(now)
        if interrupt.raised:
            return f"interrupted ({interrupt.raised})"
        arm_state = be.arm.read(self._t, dt)
        valve_state = be.valve.read(self._t, dt)
        inputs = be.io.read(self._t, dt)
        problem = self._check(arm_state, valve_state, inputs, st.last_cmd, step.q, dt, st.max_err)
        if problem is None and valve_state.open != st.valve_cmd:
            if self._t - st.valve_changed_t > self.valve_confirm_timeout_s:
                word = "open" if st.valve_cmd else "closed"
                problem = (
                    f"valve commanded {word} but not reported {word} after "
                    f"{self.valve_confirm_timeout_s:.2f} s"
                )
        if problem:
            return problem
        r = be.arm.write(self._t, dt, step.q, step.qd)
        if r and step.flow is not None and step.flow != self._flow:  # before the opening
            r = be.valve.set_flow(flow=step.flow)
            if r:
                self._flow = step.flow
                self._event("setpoints", flow=step.flow, sample=step.sample)
        if r and step.valve_open != st.valve_cmd:  # sent where it changes
            r = be.valve.write(self._t, dt, step.valve_open)
            if r:
                st.valve_cmd = step.valve_open
                st.valve_changed_t = self._t
                self._event("valve", open=step.valve_open, sample=step.sample)
        if not r:
            return f"backend write failed: {r.error}"
        t_cycle = clock.now()
        r = be.cycle(self._t, dt)
        if not r:
            return f"backend cycle failed: {r.error}"
        if clock.now() - t_cycle > opt.stall_timeout_s:
            return f"watchdog: backend cycle {cycle} stalled"
        st.cmd_open_s += dt * st.valve_cmd
        st.rep_open_s += dt * valve_state.open
        st.last_cmd = np.asarray(step.q, float)
        st.last_vel = np.asarray(step.qd, float)
        if self.log:
            self.log.sample(
                self._t,
                cycle,
                step.phase,
                step.q,
                arm_state.positions,
                st.valve_cmd,
                valve_state.open,
            )
            if self.log.error:
                return f"execution log cannot be written: {self.log.error}"
        if step.sample is not None:
            st.samples_done = step.sample + 1
        return None

    def _summary(self, st: _CycleState) -> RunSummary:
        """Final checks (valve closed, drives off) and the run's figures."""
        traj, opt, be = self.traj, self.opt, self.backend
        dt = traj.control_period_s
        final_valve = be.valve.read(self._t, dt)
        final_arm = be.arm.read(self._t, dt)
        if final_valve.open or final_valve.commanded_open:
            st.faults.append("spray valve not confirmed closed after the run")
            self._event("fault", reason=st.faults[-1])
        if opt.disable_on_stop and final_arm.enabled:
            st.faults.append("drives still enabled after the run")
            self._event("fault", reason=st.faults[-1])
        periods = np.diff(st.starts) if len(st.starts) > 2 else np.array([])

        def ms(x):
            return float(x * 1e3)

        return RunSummary(
            completed=st.stop_reason is None and len(st.faults) == 0,
            stop_reason=st.stop_reason,
            cycles=len(st.starts),
            planned_cycles=len(traj.time_s),
            control_period_s=dt,
            duration_s=st.samples_done * dt,
            wall_s=self.clock.now() - st.wall0,
            max_following_error_rad=st.max_err.tolist(),
            valve_commanded_open_s=st.cmd_open_s,
            valve_reported_open_s=st.rep_open_s,
            valve_planned_open_s=float(np.count_nonzero(traj.valve_open) * dt),
            faults=st.faults,
            cycle_period_p50_ms=ms(np.percentile(periods, 50)) if len(periods) else None,
            cycle_period_p99_ms=ms(np.percentile(periods, 99)) if len(periods) else None,
            cycle_jitter_p99_ms=ms(np.percentile(np.abs(periods - dt), 99))
            if len(periods)
            else None,
            stop_cycles=st.stop_cycles,
            late_cycles=int(st.late_cycles),
            max_lateness_ms=st.max_late * 1e3 if self.realtime else None,
            final_valve_open=bool(final_valve.commanded_open or final_valve.open),
            final_arm_enabled=bool(final_arm.enabled),
        )

    # ------------------------------------------------------------------ checks
    def _check(self, arm: ArmState, valve, inputs, last_cmd, q_cmd, dt, max_err) -> str | None:
        opt, lim, names = self.opt, self.backend.arm.limits, self.traj.joint_names
        problem = inputs.interlock_problem()
        if problem:
            return problem
        if arm.fault:
            return f"arm fault: {arm.fault}"
        if not arm.enabled:
            return "arm: drives disabled during the run"
        if valve.fault:
            return f"valve fault: {valve.fault}"
        if last_cmd is not None:
            err = np.abs(last_cmd - arm.positions)
            np.maximum(max_err, err, out=max_err)
            worst = int(err.argmax())
            if err[worst] > opt.following_error_rad:
                return (
                    f"following error on {names[worst]}: {math.degrees(err[worst]):.2f} deg > "
                    f"{math.degrees(opt.following_error_rad):.2f} deg"
                )
            step = np.abs(np.asarray(q_cmd) - last_cmd)
            jump = step > opt.setpoint_jump_factor * lim.velocity * dt + 1e-9
            if jump.any():
                j = int(np.flatnonzero(jump)[0])
                return (
                    f"set-point jump on {names[j]}: {math.degrees(step[j]):.3f} deg in one cycle "
                    f"(limit {math.degrees(lim.velocity[j] * dt):.3f} deg)"
                )
        m = opt.limit_margin_rad
        out = np.flatnonzero((arm.positions < lim.lower - m) | (arm.positions > lim.upper + m))
        if len(out):
            j = int(out[0])
            return f"joint limit: {names[j]} at {math.degrees(arm.positions[j]):.2f} deg"
        return None

    # ------------------------------------------------------------------ safe stop
    def _finish(self, last_cmd) -> str | None:
        """The program ran to its end: valve closed and confirmed, drives disabled as
        configured. Returns a stop reason if any of that did not happen."""
        be, opt = self.backend, self.opt
        self._stop_due = self.clock.now()
        dt = self.traj.control_period_s
        r = be.valve.write(self._t, dt, False)  # the plan ends closed; make sure of it
        if not r:
            return f"valve close at the end of the run failed: {r.error}"
        hold = be.arm.read(self._t, dt).positions if last_cmd is None else last_cmd
        if not self._confirm_valve_closed(hold)[1]:
            return "spray valve not reported closed at the end of the run"
        self._event("done")
        if opt.disable_on_stop:
            problem = self._disable_drives(strict=True)
            if problem:
                return f"drives not disabled at the end of the run: {problem}"
        return None

    def _safe_stop(self, reason: str, last_cmd, last_vel) -> int:
        """Valve closed first, then ramp to a halt (or hold), then disable as configured."""
        be, opt = self.backend, self.opt
        cycles = 0
        self._stop_due = self.clock.now()
        # Each step is attempted whatever the previous one did: a backend that raises must
        # not leave the valve open or the drives powered.
        try:
            r = be.valve.write(self._t, self.traj.control_period_s, False)
            if r:  # sent: only the valve's feedback confirms it (_confirm_valve_closed)
                self._event("safe_stop", reason=reason, step="valve close sent")
            else:
                self._event("fault", reason=f"valve close not sent: {r.error}{self._fail_safe()}")
        except Exception as exc:
            self._event("fault", reason=f"valve close failed: {type(exc).__name__}: {exc}")
        try:
            cycles = self._halt(last_cmd, last_vel)
        except Exception as exc:
            self._event("fault", reason=f"halt failed: {type(exc).__name__}: {exc}")
        if opt.disable_on_stop:
            try:
                problem = self._disable_drives()
                if problem is None:
                    self._event("safe_stop", step="drives disabled")
                else:
                    self._event("fault", reason=f"drive disable failed: {problem}")
            except Exception as exc:
                self._event("fault", reason=f"disable failed: {type(exc).__name__}: {exc}")
        return cycles

    def _halt(self, last_cmd, last_vel) -> int:
        """Ramp (or hold) to standstill, then wait for the valve to report closed."""
        be, opt = self.backend, self.opt
        dt = self.traj.control_period_s
        cycles = 0
        state = be.arm.read(self._t, dt)
        q = np.array(state.positions if last_cmd is None else last_cmd, float)
        v = np.zeros_like(q) if last_cmd is None else np.array(last_vel, float)
        decel = be.arm.limits.acceleration
        device_fault = state.fault is not None
        ok = True
        if StopMode(opt.stop_mode) is StopMode.RAMP and not device_fault:
            # Decelerate every joint at its own limit; at most a few seconds of cycles.
            for _ in range(int(10.0 / dt)):
                if not np.any(v):
                    break
                dv = np.minimum(np.abs(v), decel * dt)
                v = v - np.sign(v) * dv
                q = q + v * dt
                ok = bool(be.arm.write(self._t, dt, q, v)) and bool(self._stop_cycle())
                if not ok:
                    break
                cycles += 1
                self._log_stop(q)
            hold = q
        else:
            hold = state.positions
            for _ in range(max(int(0.1 / dt), 1)):
                ok = bool(be.arm.write(self._t, dt, hold, np.zeros_like(hold)))
                ok = ok and bool(self._stop_cycle())
                if not ok:
                    break
                cycles += 1
                self._log_stop(hold)
        if ok:
            self._event("safe_stop", step="motion halted", cycles=cycles)
        else:
            self._event("fault", reason=f"halt incomplete after {cycles} cycles")
        more, _ = self._confirm_valve_closed(hold)
        return cycles + more

    def _confirm_valve_closed(self, hold: np.ndarray) -> tuple[int, bool]:
        """Hold position and keep cycling until the valve reports closed (bounded).
        Returns (cycles, confirmed)."""
        be, dt = self.backend, self.traj.control_period_s
        cycles = 0
        for _ in range(max(int(self.valve_close_timeout_s / dt), 1)):
            valve = be.valve.read(self._t, dt)
            if _confirmed_closed(valve):
                self._event("safe_stop", step="valve confirmed closed")
                return cycles, True
            if valve.commanded_open:  # the close was not taken (e.g. a write timeout): resend
                be.valve.write(self._t, dt, False)
            be.arm.write(self._t, dt, hold, np.zeros_like(hold))  # a faulted arm refuses
            if not self._stop_cycle():
                break
            cycles += 1
            self._log_stop(hold)
        valve = be.valve.read(self._t, dt)
        if not _confirmed_closed(valve):
            seen = (
                "still reported open"
                if valve.open
                else "the close not taken"
                if valve.commanded_open
                else f"no valid feedback: {valve.fault}"
            )
            self._event(
                "fault", reason=f"valve close sent, not confirmed ({seen}){self._fail_safe()}"
            )
            return cycles, False
        self._event("safe_stop", step="valve confirmed closed")
        return cycles, True

    def _fail_safe(self) -> str:
        """What closes the valve when the stack cannot, as the valve driver says it."""
        valve = self.backend.valve
        if isinstance(valve, ValveFailSafe):
            with contextlib.suppress(Exception):
                return f" — {valve.fail_safe()}"
        return ""

    def _stop_cycle(self) -> Result:
        """One cycle of the stop; paced at the control period in real time (drives see the
        ramp at the rate it was planned for), as fast as the backend steps otherwise."""
        dt = self.traj.control_period_s
        if self.realtime:
            self._stop_due += dt
            wait = self._stop_due - self.clock.now()
            if wait > 0:
                self.clock.sleep(wait)
            else:
                self._stop_due -= wait  # late: restart the schedule, never catch up in a burst
        r = self.backend.cycle(self._t, dt)
        if not r:
            self._event("fault", reason=f"backend cannot cycle during the stop: {r.error}")
        return r

    def _enable_drives(self) -> str | None:
        """Request enable and cycle (no set-points) until the drives report it, bounded.
        Returns why it failed, after a disable request, or None."""
        be, dt = self.backend, self.traj.control_period_s
        r = be.arm.enable()
        if not r:
            return f"cannot enable the arm: {r.error}"
        due = self.clock.now()
        for _ in range(max(int(math.ceil(self.opt.enable_timeout_s / dt)), 1)):
            state = be.arm.read(self._t, dt)
            if state.fault:
                break
            if state.enabled:
                return None
            if self.realtime:  # one SYNC per period while enabling too (CAN drives)
                due += dt
                self.clock.sleep(max(0.0, due - self.clock.now()))
            r = be.cycle(self._t, dt)
            if not r:
                break
        state = be.arm.read(self._t, dt)
        if state.enabled and not state.fault:
            return None
        why = state.fault or (
            r.error if not r else f"not enabled after {self.opt.enable_timeout_s} s"
        )
        self._disable_drives()
        return f"cannot enable the arm: {why}"

    def _disable_drives(self, strict: bool = False) -> str | None:
        """Request disable and cycle until the drives report it (at least one cycle: the
        request rides on the next SYNC), bounded. Returns why it failed, or None. ``strict``
        (end of a program): the cycles must succeed too; in a safe stop, drives reported off
        are enough (a simulator that failed safe also turns them off)."""
        be, dt = self.backend, self.traj.control_period_s
        r = be.arm.disable()
        if not r:
            return r.error
        for _ in range(max(int(math.ceil(self.opt.disable_timeout_s / dt)), 1)):
            r = self._stop_cycle()
            if not r:
                break
            if not be.arm.read(self._t, dt).enabled:
                return None
        if strict and not r:
            return r.error
        if not be.arm.read(self._t, dt).enabled:
            return None
        return r.error if not r else f"still reported enabled after {self.opt.disable_timeout_s} s"

    def _log_stop(self, q_cmd) -> None:
        self._t += self.traj.control_period_s
        if self.log:
            dt = self.traj.control_period_s
            meas = self.backend.arm.read(self._t, dt).positions
            valve = self.backend.valve.read(self._t, dt)
            try:
                self.log.sample(self._t, -1, "stop", q_cmd, meas, False, valve.open)
            except Exception as exc:
                self.log.error = self.log.error or f"{type(exc).__name__}: {exc}"

    def _event(self, kind: str, **data) -> None:
        if self.log:
            try:
                self.log.event(self._t, kind, **data)
            except Exception as exc:  # the stop must go on whatever the log does
                self.log.error = self.log.error or f"{type(exc).__name__}: {exc}"

    def _close_log(self) -> None:
        if self.log:
            self.log.close()
