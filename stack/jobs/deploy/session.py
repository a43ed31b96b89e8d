"""A live cell for the deploy stages: the drivers opened once with the one cell builder
(``stack.hal.builder.active_cell``: configured, active, and on every ending the program ended
and every device closed), running one program after another in real time."""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np

from stack.hal.builder import CellNotReady, active_cell
from stack.hal.interfaces import DriverContext, Lifecycle
from stack.hal.protocols import LineHandshake
from stack.io import write_json_atomic
from stack.motion.programs import reduced_speed_move

from .manifest import Deployment
from .outcome import Exit, StageFailed, StepResult


class CellSession:
    """The deployment's drivers, configured and activated once; ``like``: the program the
    session runs (control period, start); ``log_dir`` receives the drivers' own files (bus
    trace)."""

    def __init__(self, dep: Deployment, like, log_dir: Path):
        from stack.motion.robot import build_robot_model

        self.dep = dep
        self.like = like
        self.desc = dep.robot()
        log_dir.mkdir(parents=True, exist_ok=True)
        self.context = DriverContext(
            robot=self.desc,
            control_period_s=like.control_period_s,
            base_pose=dep.base_pose(),
            cell_id=dep.cell_id(),
            initial_q=like.q[0],
            log_dir=log_dir,
            simulated_time=False,
            replay=False,
        )
        self.model = build_robot_model(self.desc, base_pose=dep.base_pose())
        self._open = contextlib.ExitStack()
        try:
            self.cell = self._open.enter_context(active_cell(dep.devices(), self.context))
        except CellNotReady as exc:
            raise StageFailed(Exit.NOT_READY, str(exc)) from None

    def measured_q(self) -> np.ndarray:
        return np.asarray(self.cell.arm.read(None, self.like.control_period_s).positions, float)

    def line(self) -> LineHandshake | None:
        """The device that carries the production line's handshake (the cell PLC), if any."""
        return self.cell.capability(LineHandshake)

    def recover(self) -> str | None:
        """After a fault: the drivers' fault reset, then deactivate / activate again (the
        drives walk their state machine anew, fault reset included); a reason if it fails."""
        cell = self.cell
        steps = [cell.reset]
        if cell.state is Lifecycle.ACTIVE:
            steps.append(cell.deactivate)
        steps.append(cell.activate)
        for step in steps:
            r = step()
            if not r:
                return r.error
        return None

    def move_then_run(self, traj, out: Path, steps: list, printer=None) -> StepResult | None:
        """Move to the program's start (if not there), then run it unless the move failed;
        every step goes into ``steps`` (and to ``printer``). The program's result, or None
        when it was not run."""
        r = self.move_to("move to start", traj.q[0], out / "move_to_start")
        if r is not None:
            steps.append(r)
            if printer:
                printer(r.line())
            if r.exit_code != Exit.OK:
                return None
        r = self.execute("program", traj, out)
        steps.append(r)
        if printer:
            printer(r.line())
        return r

    def execute(self, name: str, traj, out: Path, realtime: bool = True) -> StepResult:
        from stack.hal.executor import Executor, PreflightError
        from stack.motion.trajectory import _jsonable

        out.mkdir(parents=True, exist_ok=True)
        opts = self.dep.cfg.executor
        ex = Executor(self.cell, traj, opts, out, realtime=realtime, approach=False)
        try:
            summary = ex.run()
        except PreflightError as exc:
            return StepResult(name, None, out, False, {"refused": str(exc)})
        result = StepResult(name, summary, out, ex.started)
        write_json_atomic(
            out / "step.json", {**result.to_json(), "planning": _jsonable(traj.planning)}
        )
        return result

    def move_to(self, name: str, q_target, out: Path) -> StepResult | None:
        """Reduced-speed move from where the arm is to ``q_target`` (None when there),
        refused when its swept path comes closer to the part than the planner allows."""
        from stack.motion.kinematics import swept_clearance

        o = self.dep.opts
        move = reduced_speed_move(self.model, self.desc, self.measured_q(), q_target,
                                  self.like.control_period_s, o.reduced_speed_mm_s,
                                  o.reduced_speed_joint_fraction, self.like)  # fmt: skip
        if move is None:
            return None
        need = self.dep.cfg.planner.swept_clearance_m
        c = swept_clearance(self.model, move.time_s, move.q, required_m=need)
        if c.min_clearance_m is not None and c.min_clearance_m < need:
            raise StageFailed(Exit.NOT_READY,
                              f"{name}: the reduced-speed move brings {c.pair[0]} within "
                              f"{c.min_clearance_m * 1e3:.0f} mm of {c.pair[1]}; jog the robot "
                              "clear of the part first")  # fmt: skip
        r = self.execute(name, move, out)
        r.extra["max_tcp_speed_mm_s"] = move.planning["max_tcp_speed_mm_s"]
        return r

    def report(self) -> dict:
        try:
            return self.cell.run_report()
        except Exception as exc:  # a report must not hide the run's own outcome
            return {"error": str(exc)}

    def close(self) -> None:
        """End the program (valve closed, air off, drives disabled), then close the cell."""
        self._open.close()
