"""The simulated drives of one arm on their CAN bus: the simulated device a host starts
(:class:`stack.hal.simulated.SimulatedDevice`).

Transport: on python-can's in-process ``virtual`` bus the drives answer every frame at once,
in the thread that sent it (:func:`drivers.canbus.loopback.attach`), so in a lock-step run
every answer to a SYNC is on the bus before the master's ``send`` returns; a ``remote`` bus
(``ws://127.0.0.1:PORT/``) is served here on loopback with the drives attached the same way
(the virtual cell, ``python -m drivers.sim_cia402 --serve``); any other interface is opened
as python-can opens it and read by a thread.

Clock: ``host`` — the drives' own clock is the wall clock from :meth:`start` (a thread
ticks their timers every millisecond); ``external`` — it stands at 0 until the host's first
:meth:`step` and then moves only by ``step(t)``, except after :meth:`run_free`, when it runs
on from the last stepped time by the wall clock until the next ``step``.
"""

from __future__ import annotations

import contextlib
import os
import queue
import threading
import time
from pathlib import Path

import can
import canopen

from stack.hal.faults import FaultKind, FaultSpec

from . import cia301 as c
from .axes import FollowerAxis, JointScale, PlantJoints
from .drive import Cia402Drive
from .options import SimCia402Options

EDS_PATH = Path(__file__).with_name("paint_drive.eds")

#: function codes a drive sends (EMCY, TPDO 1-4, SDO answer, heartbeat): frames of our own
#: nodes heard back on a bus that echoes (udp_multicast) are not for the drives
_FROM_DRIVES = frozenset({0x080, 0x180, 0x280, 0x380, 0x480, 0x580, 0x700})


class SimulatedDrives:
    """The drives of ``scales`` (robot order; ``settings.missing`` ones absent) on the bus
    ``bus`` (``can.Bus`` keyword arguments), moving ``plant`` (a PlantAxes) or followers
    starting at ``initial_q``."""

    def __init__(
        self,
        bus: dict,
        scales: list[JointScale],
        settings: SimCia402Options,
        clock: str = "host",
        plant=None,
        initial_q=None,
        realtime: bool = False,
    ):
        self.bus_kwargs = dict(bus)
        self.scales = list(scales)
        self.settings = settings
        self.clock = clock
        self.realtime = realtime
        self._lock = threading.RLock()
        self._received: list[dict] = []
        self._open_targets: dict[int, dict] = {}
        self._pending = sorted(settings.faults, key=lambda f: f.at_s)
        self._write_error: tuple[float, float] | None = None  # [from, until) drive time
        self.bus: can.BusABC | None = None
        self.server = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._t = 0.0
        self._t0 = time.monotonic()
        self._free_since: float | None = None
        self._delivered = False
        eds = settings.eds or str(EDS_PATH)
        refuse: dict[str, dict] = {}
        for r in settings.refuse:
            refuse.setdefault(r.joint, {})[(r.index, r.subindex)] = r.abort
        self.plant = PlantJoints(plant, self.scales) if plant is not None else None
        self.drives: dict[int, Cia402Drive] = {}
        for k, s in enumerate(self.scales):
            if s.name in settings.missing:
                continue
            if self.plant is not None:
                axis = self.plant.axis(k)
            else:
                q0 = 0.0 if initial_q is None else float(initial_q[k])
                axis = FollowerAxis(s.counts(q0), settings.lag_s)
            self.drives[s.node_id] = Cia402Drive(
                s.node_id,
                axis,
                canopen.import_od(eds, s.node_id),
                self._send,
                self._record,
                identity=settings.identity.get(s.name),
                refuse=refuse.get(s.name),
                fixed_mapping=s.name in settings.fixed_mapping,
            )

    # ------------------------------------------------------------------ the device
    def start(self) -> dict:
        """Attach to the bus (serve it, for ``remote``), boot-up of every drive, the drives'
        clock started. Returns ``{"can": {bus as the stack reaches it, "nodes": [...]}}``."""
        from drivers.canbus.loopback import LoopbackCanServer, attach, serve_address

        kwargs = dict(self.bus_kwargs)
        interface = kwargs["interface"]
        if interface == "virtual":
            self.bus = attach(kwargs["channel"], self._deliver)
            self._delivered = True
        elif interface == "remote":
            self.server = LoopbackCanServer(
                *serve_address(str(kwargs["channel"])), realtime=self.realtime
            )
            self.bus = self.server.attach(self._deliver)
            kwargs["channel"] = self.server.url
            self._delivered = True
        else:
            self.bus = can.Bus(**kwargs)
        self._t0 = time.monotonic()
        with self._lock:
            for drive in self.drives.values():
                drive.boot_up(self._now())
        if self.clock == "host" or not self._delivered:
            self._start_thread()
        return {"can": {**kwargs, "nodes": sorted(self.drives)}}

    def step(self, t: float) -> None:
        with self._lock:
            self._free_since = None
            self._t = float(t)
            self._tick(self._t)

    def run_free(self) -> None:
        if self.clock == "host":
            return
        with self._lock:
            if self._free_since is None:
                self._free_since = time.monotonic()
        self._start_thread()

    def inject(self, fault: FaultSpec) -> str:
        with self._lock:
            return self._apply(fault, self._now())

    def clear(self, kind: FaultKind, joint=None) -> str:
        kind = FaultKind(kind)
        with self._lock:
            if kind is FaultKind.BUS_WRITE_ERROR:
                self._write_error = None
                return "bus_write_error cleared: the bus takes the master's frames again"
            drives = self._drives_of(kind, joint)
            for d in drives:
                if kind is FaultKind.HEARTBEAT_LOSS:
                    d.no_heartbeat = False
                elif kind is FaultKind.DRIVE_SILENT:
                    d.silent = False
                elif kind is FaultKind.TPDO_DROP:
                    d.tpdo_drop = 0
                elif kind is FaultKind.TPDO_LATE:
                    d.tpdo_delay = 0
                else:
                    raise ValueError(
                        f"clear {kind.value}: a simulated drive clears heartbeat_loss, "
                        "drive_silent, tpdo_drop, tpdo_late, bus_write_error (a drive fault "
                        "is reset by the stack: CiA 402 fault reset)"
                    )
            return f"{kind.value} cleared on {self._label(drives)}"

    def received(self) -> list[dict]:
        with self._lock:
            return [dict(e) for e in self._received]

    def status(self) -> dict:
        with self._lock:
            return {
                "drives": {
                    str(d.id): {
                        "state": d.state.value,
                        "nmt": d.nmt_state,
                        "error_code": d.error_code,
                    }
                    for d in self.drives.values()
                }
            }

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        if self.bus is not None:
            with contextlib.suppress(Exception):
                self.bus.shutdown()
            self.bus = None
        if self.server is not None:
            self.server.close()
            self.server = None

    # ------------------------------------------------------------------ faults
    def _drives_of(self, kind: FaultKind, joint) -> list[Cia402Drive]:
        if joint is None:
            if kind is FaultKind.DRIVE_FAULT:
                return list(self.drives.values())
            raise ValueError(f"{kind.value}: name the joint")
        if isinstance(joint, int) and not isinstance(joint, bool):
            if not 0 <= joint < len(self.scales):
                raise ValueError(f"{kind.value}: no joint {joint} (0..{len(self.scales) - 1})")
            scale = self.scales[joint]
        else:
            scale = next((s for s in self.scales if s.name == joint), None)
            if scale is None:
                names = ", ".join(s.name for s in self.scales)
                raise ValueError(f"{kind.value}: no drive for joint {joint!r} (joints: {names})")
        drive = self.drives.get(scale.node_id)
        if drive is None:
            raise ValueError(f"{kind.value}: the drive of {scale.name} is not on the bus")
        return [drive]

    def _label(self, drives: list[Cia402Drive]) -> str:
        names = {s.node_id: s.name for s in self.scales}
        return ", ".join(f"{names[d.id]} (node {d.id})" for d in drives)

    def _apply(self, fault: FaultSpec, t: float) -> str:
        kind = fault.kind
        if kind is FaultKind.BUS_WRITE_ERROR:
            if not self._delivered or self.server is not None:
                raise ValueError(
                    "bus_write_error: the simulated drives refuse the master's frames on an "
                    "in-process virtual bus only"
                )
            until = float("inf") if fault.duration_s is None else t + fault.duration_s
            self._write_error = (t, until)
            return "bus_write_error: the master's frames are refused" + (
                f" for {fault.duration_s:g} s" if fault.duration_s else ""
            )
        drives = self._drives_of(kind, fault.joint)
        for d in drives:
            if kind is FaultKind.DRIVE_FAULT:
                d.fault(fault.emcy_code, t)
            elif kind is FaultKind.HEARTBEAT_LOSS:
                d.no_heartbeat = True
            elif kind is FaultKind.DRIVE_SILENT:
                d.silent = True
            elif kind is FaultKind.TPDO_DROP:
                d.tpdo_drop = fault.count
            elif kind is FaultKind.TPDO_LATE:
                d.tpdo_delay = fault.delay_cycles
            elif kind is FaultKind.DRIVE_REBOOT:
                d.power_on(t)
            else:
                raise ValueError(f"{kind.value}: a simulated CiA 402 drive cannot stage it")
        if self.plant is not None:
            self.plant.flush(at_sync=False)
        what = f"{kind.value} on {self._label(drives)}"
        if kind is FaultKind.DRIVE_FAULT:
            what += f", EMCY 0x{fault.emcy_code:04X}"
        return what

    # ------------------------------------------------------------------ bus side
    def _now(self) -> float:
        if self.clock == "host":
            return time.monotonic() - self._t0
        if self._free_since is not None:
            return self._t + (time.monotonic() - self._free_since)
        return self._t

    def _send(self, can_id: int, data: bytes) -> None:
        bus = self.bus
        if bus is None:
            return
        try:
            bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        except can.CanError:
            pass  # a frame the bus lost: the master sees it missing

    def _record(self, entry: dict) -> None:
        """What a drive was sent; a run of RPDO targets is one entry (first, last, count)."""
        node = entry["node"]
        if entry["kind"] == "target":
            open_ = self._open_targets.get(node)
            if open_ is not None:
                open_["last"] = entry["value"]
                open_["count"] += 1
                return
            entry = {"t": entry["t"], "node": node, "kind": "targets", "first": entry["value"],
                     "last": entry["value"], "count": 1}  # fmt: skip
            self._open_targets[node] = entry
        else:
            self._open_targets.pop(node, None)
        self._received.append(entry)

    def _deliver(self, msg: can.Message) -> None:
        """A frame handed over by the bus in the sender's thread, as soon as it is sent."""
        with self._lock:  # the timers tick on the drives' thread, not per frame
            t = self._now()
            w = self._write_error
            if w is not None and w[0] <= t < w[1]:
                raise queue.Full  # the sender's send fails: its frame never made the bus
            self._dispatch(msg, t)

    def _dispatch(self, msg: can.Message, t: float) -> None:
        if msg.is_error_frame or msg.is_remote_frame:
            return
        can_id, data = msg.arbitration_id, bytes(msg.data)
        if can_id == c.NMT:
            if len(data) >= 2:
                for drive in self.drives.values():
                    if data[1] in (0, drive.id):
                        drive.on_nmt(data[0], t)
            synced = False
        else:
            if can_id & 0x7F in self.drives and can_id & 0x780 in _FROM_DRIVES:
                return  # our own frame, echoed
            synced = False
            for drive in self.drives.values():
                synced |= drive.on_frame(can_id, data, t)
        if self.plant is not None:
            self.plant.flush(at_sync=synced)

    def _tick(self, t: float) -> None:
        while self._pending and self._pending[0].at_s <= t + 1e-12:
            fault = self._pending.pop(0)
            self._apply(fault, t)
        for drive in self.drives.values():
            drive.tick(t)
        if self.plant is not None:
            self.plant.flush(at_sync=False)

    def _start_thread(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, name="sim-cia402", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        if self.realtime:  # below the stack's control loop (50): a drive's own processor
            with contextlib.suppress(AttributeError, OSError):
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(40))
        while not self._stop.is_set():
            msg = None
            if self._delivered:
                self._stop.wait(0.001)
            else:
                with contextlib.suppress(can.CanError, OSError, ValueError):
                    msg = self.bus.recv(0.001)
            with self._lock:
                t = self._now()
                if self.clock == "host" or self._free_since is not None:
                    self._tick(t)
                if msg is not None:
                    self._dispatch(msg, t)
