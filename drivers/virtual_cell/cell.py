"""The virtual cell process: what a real cell has, reached only over its bus and its socket.

* the CiA 402 drives (:mod:`drivers.canopen402.simdrive`, one per ``hardware.arm.joints``
  entry, same node ids, scaling and EDS) on the CAN bus named by
  ``virtual_cell.replaces.arm.bus``: served here on loopback
  (:class:`drivers.canopen402.loopback.LoopbackCanServer`, python-can-remote on a ``virtual``
  channel the drives attach to; another process's master connects as a ``remote`` client),
  on their own thread and the wall clock;
* the paint-supply PLC (:mod:`drivers.sim_plc`, same register map, heartbeat
  watchdog, valve delays) as a Modbus TCP server on ``virtual_cell.replaces.valve.host/port``;
* the Drake-simulated arm (:class:`stack.sim.backend.DrakeSimBackend`) that the drives move
  (set-point at the SYNC, position actual from the plant), stepped on the wall clock at the
  control period, laying film on the part from the PLC valve's real state (paint flowing).

A small line-oriented JSON control port on 127.0.0.1 injects faults, plays the production
line (part present, cycle start, operator reset) and writes the film; see
:mod:`drivers.virtual_cell.control`.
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
from stack.hal.faults import FaultSpec
from stack.io import write_json_atomic, write_stream_atomic

log = logging.getLogger("virtual_cell")

#: CAN function codes a drive sends (EMCY, TPDO 1-4, SDO answer, heartbeat)
_FROM_DRIVES = frozenset({0x080, 0x180, 0x280, 0x380, 0x480, 0x580, 0x700})

#: no SYNC for this long: the plant steps on the wall clock (a late SYNC is not a quiet bus)
QUIET_BUS_S = 0.05


class _LockedCell:
    """The Drake cell as the drives' thread sees it: every call under the cell lock (the
    stepping loop holds it while it advances the plant)."""

    def __init__(self, cell, lock: threading.RLock):
        self._cell, self._lock = cell, lock

    def joint_index(self, name):
        return self._cell.joint_index(name)

    def positions(self):
        with self._lock:
            return self._cell.positions().copy()

    def velocities(self):
        with self._lock:
            return self._cell.velocities().copy()

    @property
    def enabled(self) -> bool:
        return self._cell.enabled

    @property
    def drive_fault(self):
        return self._cell.drive_fault

    def enable(self) -> None:
        with self._lock:
            self._cell.enable()

    def disable(self) -> None:
        with self._lock:
            self._cell.disable()

    def set_target(self, q, qd) -> None:
        with self._lock:
            self._cell.set_target(q, qd)


def _realtime_thread(priority: int = 40) -> bool:
    """SCHED_FIFO for the calling thread where the OS allows it (below the stack's control
    loop at 50): the drives answer SYNCs even while the host is busy."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (AttributeError, OSError):
        return False


def _synced_drives_class():
    from drivers.canopen402 import objects as o
    from drivers.canopen402.simdrive import SimulatedDrives

    class SyncedDrives(SimulatedDrives):
        """The drives, telling the plant loop each SYNC they processed (set-points applied,
        TPDOs sent): the plant then advances one period, as in a lock-step run."""

        def __init__(self, bus, drives, on_sync):
            super().__init__(bus, drives)
            self._on_sync = on_sync

        def dispatch(self, msg, t: float) -> None:
            super().dispatch(msg, t)
            if msg.arbitration_id == o.SYNC_COB and not msg.is_error_frame:
                self._on_sync()

        def start_thread(self, clock=None, delivered: bool = False) -> None:
            """``delivered``: the loopback bus hands each frame over (the base class's
            delivered mode). Else the base class's serving thread, lighter: the drives' own
            TPDOs / heartbeats / SDO answers are dropped unread (udp_multicast hands every
            frame a process sends back to it), and the drives' timers tick once per
            millisecond, not per frame."""
            if delivered:
                super().start_thread(clock, realtime=True, delivered=True)
                return
            if self._thread is not None:
                return
            t0 = time.monotonic()
            clock = clock or (lambda: time.monotonic() - t0)
            self._stop.clear()
            own = set(self.drives)

            def serve() -> None:
                _realtime_thread()
                last_tick = -1.0
                while not self._stop.is_set():
                    msg = self.bus.recv(0.001)
                    t = clock()
                    self.now = t
                    if t - last_tick >= 0.001:
                        last_tick = t
                        for drive in self.drives.values():
                            drive.tick(t)
                    if msg is None:
                        continue
                    cid = msg.arbitration_id
                    if cid & 0x7F in own and cid & 0x780 in _FROM_DRIVES:
                        continue
                    self.dispatch(msg, t)

            self._thread = threading.Thread(target=serve, name="sim-drives", daemon=True)
            self._thread.start()

    return SyncedDrives


def _SyncedDrives(bus, drives, on_sync):  # noqa: N802 - a class made on first use
    return _synced_drives_class()(bus, drives, on_sync)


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
    """Build with :meth:`from_config`, then :meth:`start`, :meth:`run_until` and
    :meth:`close`."""

    def __init__(self, cfg, out: Path):
        self.cfg, self.out = cfg, Path(out)
        if cfg.virtual_cell is None:
            raise ConfigError(f"{cfg.source.label}: virtual_cell: not given")
        from .transports import check_served_bus

        self.opts = cfg.virtual_cell
        check_served_bus(cfg)
        self.devices = cfg.virtual_hardware().devices()
        self.arm_opt = self.devices["arm"]
        self.plc_opt = self.devices["valve"]
        for role, driver in (("arm", "canopen-402"), ("valve", "modbus-plc"), ("io", "modbus-plc")):
            if self.devices[role].driver != driver:
                raise ConfigError(
                    f"virtual_cell: simulates a {driver} {role}, hardware.{role}.driver is "
                    f"{self.devices[role].driver!r}"
                )
        if self.arm_opt.simulate is not None:
            raise ConfigError(
                "virtual_cell: hardware.arm.simulate is set (drives simulated inside the stack); "
                "the virtual cell stands for real drives: remove it"
            )
        if self.plc_opt.transport != "tcp":
            raise ConfigError("virtual_cell: the simulated PLC serves Modbus TCP (transport: tcp)")
        self.period_s = 0.004
        self.lock = threading.RLock()
        self.line = LineState()
        self.events: list[dict] = []
        self._stop = threading.Event()
        self._enabled_at: float | None = None
        self._pending: list[FaultSpec] = sorted(self.opts.faults, key=lambda f: f.at_s)
        self._t0 = time.monotonic()
        self.sim = self.drives = self.plc = self.control = self.can_server = None
        self.steps = 0
        self._last_step: float | None = None
        self.late_steps = 0
        self.max_late_s = 0.0

    # ------------------------------------------------------------------ build
    def start(self) -> dict:
        """Plan the part's film points, build the Drake cell, open the bus, start the drives,
        the PLC server and the control port. Returns the endpoints."""
        import can

        from drivers.canopen402.backend import CanOpen402Backend, PlantAxis, _PlantGroup
        from drivers.canopen402.loopback import LoopbackCanServer, serve_address
        from drivers.canopen402.simdrive import SimulatedDrive
        from drivers.sim_plc import Simulator as PlcSimulator
        from stack.hal.interfaces import DriverContext
        from stack.hal.simulated import SimulationContext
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
        cell = self.sim.cell
        cell.paint_source = self._paint_flowing

        # the PLC, as the stack's driver would meet it
        p = self.plc_opt
        try:
            self.plc = PlcSimulator.create(
                p,
                PlcSimulator.Options(scan_period_s=self.period_s),
                SimulationContext(robot=desc, control_period_s=self.period_s, clock="host"),
            )
            started = self.plc.start()
        except (RuntimeError, ValueError) as exc:
            raise ConfigError(f"virtual_cell: PLC on {p.host}:{p.port}: {exc}") from None
        host, port = started["modbus"]["host"], started["modbus"]["port"]
        watchdog = started["plc_watchdog_s"]

        # the drives, moving the simulated arm
        be = CanOpen402Backend.create(self.arm_opt, context)
        self.joints = be.joints
        group = _PlantGroup(_LockedCell(cell, self.lock), be.joints)
        drives = [
            SimulatedDrive(j.node_id, PlantAxis(group, i, j)) for i, j in enumerate(be.joints)
        ]
        bus_opt = self.arm_opt.bus.can_kwargs()
        try:
            if bus_opt["interface"] == "remote":  # served here on loopback, drives attached
                where = serve_address(str(bus_opt["channel"]))
                self.can_server = LoopbackCanServer(*where, realtime=True)
                bus = self.can_server.attach(self._on_frame)
                bus_opt["channel"] = self.can_server.url
            else:  # udp_multicast (allow_off_host): a simulation spread over machines
                bus = can.Bus(**bus_opt)
        except Exception as exc:  # python-can raises many kinds for a bus it cannot open
            self.plc.close()
            if self.can_server is not None:
                self.can_server.close()
            raise ConfigError(
                f"virtual_cell: cannot serve CAN bus {bus_opt['interface']}:{bus_opt['channel']}: "
                f"{exc}"
            ) from None
        self.drives = _SyncedDrives(bus, drives, self.step)
        t0 = self._t0
        self.drives.start(0.0)
        self.drives.start_thread(lambda: time.monotonic() - t0, self.can_server is not None)

        self.control = ControlServer(self, self.opts.control_port)
        control_port = self.control.start()
        self.endpoints = {
            "can": {**bus_opt, "nodes": [j.node_id for j in be.joints]},
            "modbus": {"host": host, "port": port, "device_id": p.device_id},
            "control": {"host": "127.0.0.1", "port": control_port},
            "plc_watchdog_s": watchdog,
            "log": str(self.out / "virtual_cell.log"),
            "pid": os.getpid(),
        }
        write_json_atomic(self.out / "virtual_cell.json", self.endpoints)
        self.event("started", **self.endpoints)
        gc.collect()
        gc.freeze()  # what start built is never collected: no long pauses mid-stroke
        return self.endpoints

    # ------------------------------------------------------------------ the loop
    def _on_frame(self, msg) -> None:
        """A frame on the loopback bus, handed to the drives in its sender's thread."""
        if self.drives is not None:
            self.drives.deliver(msg)

    def _paint_flowing(self) -> bool:
        return self.plc.paint_flowing()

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
        """The plant steps one control period per SYNC, in the drives' thread right after the
        drives took that SYNC's set-points and sent their TPDOs (a CSP drive's interpolator is
        locked to the master's SYNC; the order is that of a lock-step run). While the bus is
        quiet (no master, drives disabled) this loop steps it on the wall clock, so valve
        delays, the PLC and the film go on."""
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
        """Mirror the line state into the PLC image; follow the stack's cycle done."""
        ln = self.line
        with self.plc.lock:
            done, code = self.plc.line_report()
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
            self.plc.set_line_inputs(ln.part_present, ln.cycle_start, ln.operator_reset)

    # ------------------------------------------------------------------ faults
    def inject(self, fault: FaultSpec) -> str:
        from drivers.canopen402.faults import DriveFault, HeartbeatStop, NodeSilent

        kind = fault.kind
        t = self.drives.now
        if kind in ("drive_fault", "heartbeat_loss", "drive_silent"):
            node = next((j.node_id for j in self.joints if j.name == fault.joint), None)
            if node is None:
                raise ConfigError(f"fault {kind}: no drive for joint {fault.joint!r}")
            spec = {
                "drive_fault": lambda: DriveFault(node, t, fault.emcy_code),
                "heartbeat_loss": lambda: HeartbeatStop(node, t),
                "drive_silent": lambda: NodeSilent(node, t),
            }[kind]()
            self.drives.drives[node].schedule(spec)
            what = f"{kind} on {fault.joint} (node {node})"
            if kind == "drive_fault":
                what += f", EMCY 0x{fault.emcy_code:04X}"
        else:
            self.plc.inject(fault)
            what = kind
        self.event("fault injected", fault=what)
        return what

    def clear(self, kind: str, joint: str | None = None) -> str:
        """Undo an E-stop, door, pressure drop, or a drive's heartbeat / silence (a drive
        fault with EMCY is reset by the stack: CiA 402 fault reset)."""
        plc_kind = ("estop", "door_open", "pressure_drop")
        if kind in ("heartbeat_loss", "drive_silent"):
            node = next((j.node_id for j in self.joints if j.name == joint), None)
            if node is None:
                raise ConfigError(f"clear {kind}: no drive for joint {joint!r}")
            d = self.drives.drives[node]
            if kind == "heartbeat_loss":
                d._no_heartbeat = False
            else:
                d._silent = False
        elif kind in plc_kind:
            self.plc.clear(kind)
        else:
            raise ConfigError(
                f"clear: {kind!r} cannot be cleared (estop, door_open, pressure_drop, "
                "heartbeat_loss, drive_silent)"
            )
        self.event("fault cleared", fault=kind, joint=joint)
        return kind

    # ------------------------------------------------------------------ reports
    def event(self, what: str, **data) -> None:
        entry = {"t_s": round(time.monotonic() - self._t0, 4), "event": what, **data}
        self.events.append(entry)
        log.info("%s %s", what, json.dumps(data) if data else "")

    def status(self) -> dict:
        cell = self.sim.cell
        drives = {
            str(d.id): {
                "state": d.state.value,
                "nmt": d.nmt_state,
                "error_code": d.error_code,
            }
            for d in self.drives.drives.values()
        }
        with self.lock:
            q = cell.positions().tolist()
        return {
            "t_s": time.monotonic() - self._t0,
            "sim_time_s": cell.time,
            "steps": self.steps,
            "late_steps": self.late_steps,
            "q": q,
            "arm_enabled": bool(cell.enabled),
            "drives": drives,
            **self.plc.status(),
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
        if self.drives is not None:
            self.drives.close()
        if self.can_server is not None:
            self.can_server.close()
        if self.plc is not None:
            self.plc.close()
        if self.sim is not None:
            self.sim.close()
        self.event("stopped", steps=self.steps, late_steps=self.late_steps)
        write_json_atomic(self.out / "virtual_cell_events.json", self.events)
