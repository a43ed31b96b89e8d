"""The virtual cell process: what a real cell has, reached only over its transports.

* every device of the cell (``hardware:``) as its simulated device (found through the
  simulated-device registry, ``simulator_for(driver)``), on the transport
  ``virtual_cell.replaces`` names for it — the drives on the CAN bus served here on loopback,
  the PLC as a Modbus TCP server on 127.0.0.1 — with its settings from
  ``virtual_cell.devices.<role>``, on the wall clock;
* the Drake-simulated arm (:class:`stack.sim.backend.DrakeSimBackend`) the drives move
  (set-points at the SYNC, positions from the plant), stepped one control period per SYNC
  right after the drives took it, laying film on the part from the real paint flow at the
  simulated gun (a device offering :class:`stack.hal.simulated.SimulatedPaintFlow`).

A small line-oriented JSON control port on 127.0.0.1 injects faults (to the device that
stages that kind), plays the production line (part present, cycle start, operator reset,
through a :class:`stack.hal.simulated.SimulatedLine`) and writes the film; see
:mod:`stack.jobs.virtual_cell.control`.
"""

from __future__ import annotations

import gc
import json
import logging
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stack.errors import ConfigError
from stack.hal.faults import FaultKind, FaultSpec
from stack.hal.simulated import SimulatedLine, SimulatedPaintFlow, SimulationHost
from stack.io import write_json_atomic, write_stream_atomic

log = logging.getLogger("virtual_cell")

#: no SYNC for this long: the plant steps on the wall clock (a late SYNC is not a quiet bus)
QUIET_BUS_S = 0.05


class _SyncedPlant:
    """The Drake arm as the cell's simulated drives see it (a PlantAxes): every call under
    the cell lock (the stepping loop holds it while it advances the plant), and at each SYNC
    the plant steps one control period right after the drives took that SYNC's set-points
    and sent their answers (a CSP drive's interpolator is locked to the master's SYNC)."""

    def __init__(self, axes, lock: threading.RLock, on_sync):
        self._axes, self._lock, self._on_sync = axes, lock, on_sync

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._axes.joint_names

    def positions(self):
        with self._lock:
            return self._axes.positions().copy()

    def velocities(self):
        with self._lock:
            return self._axes.velocities().copy()

    def command(self, positions, velocities, powered, at_sync: bool = True) -> None:
        with self._lock:
            self._axes.command(positions, velocities, powered, at_sync)
            if at_sync:
                self._on_sync()


@dataclass
class LineState:
    """The production line side of the PLC (handshake inputs the stack reads)."""

    part_present: bool = False
    cycle_start: bool = False
    operator_reset: bool = False
    cycles_done: int = 0
    results: list[int] = field(default_factory=list)
    _done_seen: bool = False
    _left_at: float | None = None


class VirtualCell:
    """Build it, then :meth:`start`, :meth:`run_until` and :meth:`close`."""

    def __init__(self, cfg, out: Path):
        self.cfg, self.out = cfg, Path(out)
        if cfg.virtual_cell is None:
            raise ConfigError(f"{cfg.source.label}: virtual_cell: not given")
        from .transports import served_devices

        self.opts = cfg.virtual_cell
        self.served = served_devices(cfg)  # {role: (entry as served, simulator)}
        given = self.opts.devices.settings() if self.opts.devices is not None else {}
        self.settings = {}
        for role, (entry, simulator) in self.served.items():
            # roles on one device (valve and I/O on one PLC) share the settings given once
            same = [r for r, (e, _) in self.served.items() if e == entry and r in given]
            self.settings[role] = given[same[0]] if same else simulator.Options()
        for i, f in enumerate(self.opts.faults):
            if self._stager(f.kind) is None:
                raise ConfigError(
                    f"virtual_cell.faults.{i}: no device of the virtual cell stages "
                    f"{f.kind.value!r} ({self._stageable()})"
                )
        self.period_s = 0.004
        self.lock = threading.RLock()
        self.line = LineState()
        self.events: list[dict] = []
        self._stop = threading.Event()
        self._enabled_at: float | None = None
        self._pending: list[FaultSpec] = sorted(self.opts.faults, key=lambda f: f.at_s)
        self._t0 = time.monotonic()
        self.sim = self.host = self.control = None
        self.steps = 0
        self._last_step: float | None = None
        self.late_steps = 0
        self.max_late_s = 0.0

    def _stager(self, kind: FaultKind) -> str | None:
        """The role whose simulated device stages ``kind`` (the first, in role order)."""
        return next((r for r, (_, sim) in self.served.items() if kind in sim.faults), None)

    def _stageable(self) -> str:
        kinds = {k.value for _, sim in self.served.values() for k in sim.faults}
        return "stages: " + ", ".join(sorted(kinds))

    # ------------------------------------------------------------------ build
    def start(self) -> dict:
        """Plan the part's film points, build the Drake cell, start every simulated device
        on its transport and the control port. Returns the endpoints."""
        from stack.hal.interfaces import DriverContext
        from stack.jobs.paths import plan_paths
        from stack.motion.robot import load_robot_description
        from stack.sim.backend import DrakeSimBackend

        from .control import ControlServer

        cfg = self.cfg
        self.out.mkdir(parents=True, exist_ok=True)
        self.period_s = cfg.planner.timing.control_period_s
        desc = load_robot_description(cfg.robot.robot_yaml())
        paths = plan_paths(cfg)
        c = paths.coating
        mesh = paths.workpiece.mesh
        self.n_vertices = len(c.vertex_ids)
        self.vertex_ids = c.vertex_ids
        self.paths = paths
        film_points = np.vstack([mesh.vertices[c.vertex_ids], c.sample_points])
        film_normals = np.vstack([paths.workpiece.vertex_normals[c.vertex_ids], c.sample_normals])
        pose = cfg.robot.base_pose.as_dict()
        sim_opt = self.opts.sim
        if self.opts.start_q_deg is not None:
            sim_opt = sim_opt.model_copy(update={"start_q_deg": self.opts.start_q_deg})
        elif "start" not in sim_opt.model_fields_set:
            sim_opt = sim_opt.model_copy(update={"start": "home"})
        context = DriverContext(
            robot=desc,
            control_period_s=self.period_s,
            base_pose=pose,
            workpiece=paths.workpiece,
            deposition_model=paths.model,
            film_points=film_points,
            film_normals=film_normals,
            cell_id=cfg.identity(),
            log_dir=self.out,
            simulated_time=False,
            replay=self.opts.replay,
        )
        self.sim = DrakeSimBackend.create(sim_opt, context)
        for step in (self.sim.configure, self.sim.activate):
            r = step()
            if not r:
                raise ConfigError(f"virtual_cell: simulated arm: {r.error}")
        plant = _SyncedPlant(self.sim.plant_axes(), self.lock, self.step)
        entries = {role: entry for role, (entry, _) in self.served.items()}
        self.host = SimulationHost(self.settings, entries, context, realtime=True, plant=plant)
        try:
            served = self.host.start()
        except (ConfigError, OSError, RuntimeError, ValueError) as exc:
            self.host.close()
            text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise ConfigError(f"virtual_cell: {text}") from None
        flow = self.host.capability(SimulatedPaintFlow)
        if flow is not None:  # the film follows the paint that really flows at the gun
            self.sim.cell.paint_source = flow.paint_flowing

        self.control = ControlServer(self, self.opts.control_port)
        control_port = self.control.start()
        self.endpoints = {
            **served,
            "control": {"host": "127.0.0.1", "port": control_port},
            "log": str(self.out / "virtual_cell.log"),
            "pid": os.getpid(),
        }
        write_json_atomic(self.out / "virtual_cell.json", self.endpoints)
        self.event("started", **self.endpoints)
        gc.collect()
        gc.freeze()  # what start built is never collected: no long pauses mid-stroke
        return self.endpoints

    # ------------------------------------------------------------------ the loop
    def step(self, on_sync: bool = True) -> None:
        """One control period of the plant (film, valve, E-stop timers included); a SYNC
        more than 3 periods after the last step counts as late."""
        with self.lock:
            now = time.monotonic()
            last = self._last_step
            if on_sync and last is not None and 3 * self.period_s < now - last < QUIET_BUS_S:
                self.late_steps += 1
                self.max_late_s = max(self.max_late_s, now - self._last_step)
            self._last_step = now
            self.sim.cell.advance(self.period_s)
            self.steps += 1

    def run_until(self, stop: threading.Event | None = None) -> None:
        """The plant steps one control period per SYNC, in the thread that delivered it to
        the drives right after they took that SYNC's set-points and sent their TPDOs (the
        order of a lock-step run). While the bus is quiet (no master, drives disabled) this
        loop steps it on the wall clock, so valve delays, the PLC and the film go on."""
        stop = stop or self._stop
        period = self.period_s
        while not stop.is_set() and not self._stop.is_set():
            stop.wait(period)
            last = self._last_step
            if last is None or time.monotonic() - last > QUIET_BUS_S:
                self.step(on_sync=False)
            self._supervise()

    def _supervise(self) -> None:
        """Configured faults (after the drives were first enabled) and the line."""
        cell = self.sim.cell
        now = time.monotonic()
        if self._enabled_at is None and cell.enabled:
            self._enabled_at = now
            self.event("drives enabled")
        if self._enabled_at is not None:
            while self._pending and self._pending[0].at_s <= now - self._enabled_at:
                self.inject(self._pending.pop(0))
        self._line(now)

    def _line(self, now: float) -> None:
        """The line's inputs to the cell PLC; follow the stack's cycle done."""
        plc = self.host.capability(SimulatedLine)
        if plc is None:
            return
        ln = self.line
        done, code = plc.line_report()
        if done and not ln._done_seen:
            ln.cycles_done += 1
            ln.results.append(code)
            self.event("cycle done", result_code=code, cycle=ln.cycles_done)
            if self.opts.line.auto:
                ln.part_present = ln.cycle_start = False
                ln._left_at = now
        ln._done_seen = done
        if self.opts.line.auto and not ln.part_present and not done:
            if ln._left_at is None or now - ln._left_at >= self.opts.line.part_interval_s:
                ln.part_present = ln.cycle_start = True
                self.event("part arrived, cycle start")
        plc.set_line_inputs(ln.part_present, ln.cycle_start, ln.operator_reset)

    # ------------------------------------------------------------------ faults
    def inject(self, fault: FaultSpec) -> str:
        """Stage ``fault`` now, in the device that stages its kind."""
        role = self._stager(fault.kind)
        if role is None:
            raise ConfigError(
                f"fault {fault.kind.value}: no device of the virtual cell stages it "
                f"({self._stageable()})"
            )
        what = self.host.device(role).inject(fault)
        self.event("fault injected", fault=what)
        return what

    def clear(self, kind: str, joint: str | None = None) -> str:
        """Undo a fault a real device recovers from (an E-stop released, a door closed, a
        drive's heartbeat back); a drive fault with EMCY is reset by the stack (CiA 402)."""
        kind = FaultKind(kind)
        role = self._stager(kind)
        if role is None:
            raise ConfigError(f"clear {kind.value}: no device of the virtual cell stages it")
        self.host.device(role).clear(kind, joint)
        self.event("fault cleared", fault=kind.value, joint=joint)
        return kind.value

    # ------------------------------------------------------------------ reports
    def event(self, what: str, **data) -> None:
        entry = {"t_s": round(time.monotonic() - self._t0, 4), "event": what, **data}
        self.events.append(entry)
        log.info("%s %s", what, json.dumps(data) if data else "")

    def status(self) -> dict:
        cell = self.sim.cell
        devices: dict = {}
        for device in self.host.unique_devices:
            devices.update(device.status())
        with self.lock:
            q = cell.positions().tolist()
        return {
            "t_s": time.monotonic() - self._t0,
            "sim_time_s": cell.time,
            "steps": self.steps,
            "late_steps": self.late_steps,
            "q": q,
            "arm_enabled": bool(cell.enabled),
            **devices,
            "spray_time_s": self.sim.simulated_spray_time_s(),
            "line": {
                "part_present": self.line.part_present,
                "cycle_start": self.line.cycle_start,
                "cycles_done": self.line.cycles_done,
                "results": list(self.line.results),
            },
        }

    def film(self, path: Path | None = None) -> dict:
        """Write the film laid so far (``film.npz``: vertex and gauge-point film in µm, the
        points) and its statistics; returns the file and the figures."""
        from stack.surface.coating import ThicknessStats

        path = Path(path) if path else self.out / "film.npz"
        with self.lock:
            film = self.sim.film_um()
            points = self.sim.film_points
        n = self.n_vertices
        q_d, tol = self.cfg.paint.target_um, self.cfg.paint.tolerance_um

        def write(fh):
            np.savez_compressed(fh, film_um=film, points=points, n_vertices=n)

        write_stream_atomic(path, write)
        stats = {
            "file": str(path),
            "samples": ThicknessStats.of(film[n:], q_d, tol).to_json(),
            "vertices": ThicknessStats.of(film[:n], q_d, tol).to_json(),
            "spray_time_s": self.sim.simulated_spray_time_s(),
        }
        self.event("film written", file=str(path))
        return stats

    def reset_film(self) -> None:
        with self.lock:
            f = self.sim.cell.film
            if f is not None:
                f.flush()
                f.film_um[:] = 0.0
                f.spray_time_s = 0.0
        self.event("film reset")

    def replay(self) -> str | None:
        if not self.opts.replay:
            return None
        film = self.sim.film_um()
        vertex_film = np.zeros(len(self.paths.workpiece.mesh.vertices))
        vertex_film[self.vertex_ids] = film[: self.n_vertices]
        with self.lock:
            p = self.sim.save_replay(
                self.out / "replay.html",
                film_um=vertex_film,
                target_um=self.cfg.paint.target_um,
                tolerance_um=self.cfg.paint.tolerance_um,
            )
        return str(p) if p else None

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        """Film (and replay) written, every thread and socket released."""
        if self.sim is not None and self.sim.cell is not None:
            try:
                self.film()
                self.replay()
            except Exception as exc:  # the exit must still release the bus and the port
                log.error("film at exit not written: %s", exc)
        if self.control is not None:
            self.control.stop()
        if self.host is not None:
            self.host.close()
        if self.sim is not None:
            self.sim.close()
        self.event("stopped", steps=self.steps, late_steps=self.late_steps)
        write_json_atomic(self.out / "virtual_cell_events.json", self.events)
