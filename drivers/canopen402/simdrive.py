"""A simulated CiA 402 servo drive (cyclic synchronous position) on any python-can bus.

``canopen.LocalNode`` gives the object dictionary (from ``paint_drive.eds``) and the SDO
server; this module adds what a drive needs beyond that: NMT states with boot-up, a
heartbeat producer on the drive's own clock, RPDOs applied and TPDOs sent on SYNC
(transmission type 1..240), PDO mapping checks as a real drive makes them, the CiA 402 state
machine of :mod:`.statemachine` (quick stop and fault reaction ramps, fault reset), CSP
interpolation, software position limits 0x607D, following-error supervision 0x6065/0x6066
(fault + EMCY 0x8611), a SYNC-loss watchdog (0x2000) and the injected faults of
:mod:`.faults`.

Motion: each drive moves an :class:`Axis` - a :class:`FollowerAxis` (velocity- and
acceleration-limited follower with a first-order lag) or any plant adapter (the backend
connects the Drake-simulated arm). Units on the drive side are encoder counts.

Timing: :class:`SimulatedDrives` either runs its own receive thread on the wall clock
(``start_thread``) or is pumped (``pump(t)``) by its owner with the run's clock - the
simulated-time mode in which every answer to a SYNC is on the bus before ``pump`` returns.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import can
import canopen
from canopen.sdo import SdoAbortedError
from pydantic import ValidationError

from stack.io import write_json_atomic

from . import objects as o
from .faults import (
    DriveFault,
    DriveSideFault,
    HeartbeatStop,
    NodeReboot,
    NodeSilent,
    TpdoDrop,
    TpdoLate,
)
from .statemachine import (
    POWERED,
    STATUS_PATTERN,
    SW_DRIVE_FOLLOWS,
    SW_FOLLOWING_ERROR,
    SW_INTERNAL_LIMIT,
    SW_REMOTE,
    SW_TARGET_REACHED,
    SW_VOLTAGE_ENABLED,
    Command,
    State,
    command_of,
    find_transition,
)

EDS_PATH = Path(__file__).with_name("paint_drive.eds")

_INT_FORMATS = {  # (signed, bits) -> struct format
    (False, 8): "<B",
    (True, 8): "<b",
    (False, 16): "<H",
    (True, 16): "<h",
    (False, 32): "<I",
    (True, 32): "<i",
}


class Axis(Protocol):
    """What a drive moves (motor side, counts)."""

    def on_sync(self, period_s: float, max_velocity: float, max_acceleration: float) -> None:
        """The interpolation period ending at this SYNC has passed."""

    def sample(self) -> tuple[float, float]:
        """(position counts, velocity counts/s) now."""

    def command(self, demand: float, velocity: float, powered: bool) -> None:
        """Position demand (+ velocity feed-forward) for the coming period; ``powered``
        False = torque off, brake holds."""


class FollowerAxis:
    """Velocity- and acceleration-limited follower with a first-order lag ``lag_s``.

    Each SYNC it moves for one interpolation period towards the demand of the previous
    one; unpowered it stands still (brake)."""

    def __init__(self, position: float = 0.0, lag_s: float = 0.0):
        self.position = float(position)
        self.velocity = 0.0
        self.lag_s = lag_s
        self._demand = self.position
        self._velocity_ff = 0.0
        self._powered = False

    def on_sync(self, period_s: float, max_velocity: float, max_acceleration: float) -> None:
        if not self._powered:
            self.velocity = 0.0
            return
        alpha = 1.0 if self.lag_s <= 0 else 1.0 - math.exp(-period_s / self.lag_s)
        v = alpha * (self._demand - self.position) / period_s
        dv = max_acceleration * period_s
        v = min(max(v, self.velocity - dv), self.velocity + dv)
        v = min(max(v, -max_velocity), max_velocity)
        self.position += v * period_s
        self.velocity = v

    def sample(self) -> tuple[float, float]:
        return self.position, self.velocity

    def command(self, demand: float, velocity: float, powered: bool) -> None:
        self._demand, self._velocity_ff, self._powered = demand, velocity, powered


@dataclass
class _Pdo:
    cob_id: int
    valid: bool
    trans_type: int
    entries: list[tuple[int, int, str]]  # (index, subindex, struct format)
    size: int


class _Tx:
    """What canopen's SDO server sends through (a ``Network`` stand-in)."""

    def __init__(self, drive: SimulatedDrive):
        self._drive = drive

    def send_message(self, can_id: int, data, remote: bool = False) -> None:
        self._drive.send(can_id, bytes(data))


class SimulatedDrive:
    """One CiA 402 drive: node ``node_id`` moving ``axis``.

    ``identity``: (vendor id, product code) to report instead of the EDS values;
    ``refuse``: {(index, subindex): abort code} writes this drive rejects;
    ``fixed_mapping``: mapping writes are acknowledged but not applied (a drive with a
    fixed PDO layout that does not say so - the master's read-back must catch it).
    """

    def __init__(
        self,
        node_id: int,
        axis: Axis | None = None,
        eds: str | Path = EDS_PATH,
        identity: tuple[int, int] | None = None,
        refuse: dict[tuple[int, int], int] | None = None,
        fixed_mapping: bool = False,
    ):
        self.id = node_id
        self.axis = axis if axis is not None else FollowerAxis()
        self.od = canopen.import_od(str(eds), node_id)
        self.node = canopen.LocalNode(node_id, self.od)
        # LocalNode wires its NmtSlave heartbeat to a wall-clock periodic task; this drive's
        # heartbeat runs on the drive's own clock (simulated time when pumped), so only our
        # write checks stay.
        self.node._write_callbacks[:] = [self._on_write]
        self.node.add_read_callback(self._on_read)
        self.node.sdo.network = _Tx(self)
        self.node.set_data = _store_unless_ignored(self.node.set_data)
        self._dynamic = {  # objects whose value is the drive's state, read when asked
            o.STATUSWORD: self.statusword,
            o.POSITION_ACTUAL: lambda: int(round(self.axis.sample()[0])),
            o.VELOCITY_ACTUAL: lambda: int(round(self.axis.sample()[1])),
            o.POSITION_DEMAND: lambda: int(round(self.demand)),
            o.FOLLOWING_ERROR_ACTUAL: lambda: int(round(self.following_error)),
            o.MODES_OF_OPERATION_DISPLAY: lambda: self.param(o.MODES_OF_OPERATION),
            o.ERROR_CODE: lambda: self.error_code,
            o.ERROR_REGISTER: lambda: self.error_register,
            o.CONTROLWORD: lambda: self.controlword,
            o.TARGET_POSITION: lambda: self.target,
        }
        self._identity = identity
        self._refuse = dict(refuse or {})
        self._fixed_mapping = fixed_mapping
        self.send_frame = None  # set by SimulatedDrives: callable(can.Message)
        self.now = 0.0
        self.events: list[tuple[float, str]] = []  # (time, what) for tests and logs
        self._faults: list[DriveSideFault] = []
        self._boot(0.0, send=False)

    # ------------------------------------------------------------------ lifecycle
    def _boot(self, t: float, send: bool = True) -> None:
        """Power-on / reset node: dictionary back to the EDS, state machine 0 -> 1."""
        self.node.data_store.clear()
        if self._identity is not None:
            vendor, product = self._identity
            self.node.data_store[o.IDENTITY] = {
                1: struct.pack("<I", vendor),
                2: struct.pack("<I", product),
            }
        self._cache: dict[tuple[int, int], int] = {}
        self.nmt_state = 0
        self.state = State.START
        self.controlword = 0
        self.target = 0
        self.velocity_offset = 0
        self.demand = self.axis.sample()[0]
        self.demand_velocity = 0.0
        self.error_code = 0
        self.error_register = 0
        self.following_error = 0.0
        self._fe_since: float | None = None
        self._limited = False
        self._last_sync: float | None = None
        self._last_motion = t
        self._rpdo_buffer: dict[int, bytes] = {}
        self._late: deque[tuple[int, int, bytes]] = deque()
        self._sync_count = 0
        self._silent = self._no_heartbeat = False
        self._tpdo_drop: int | None = 0
        self._tpdo_delay = 0
        self._run(Command.POWER_ON)
        self._run(Command.INIT_DONE)
        self._compile_pdos()
        self._boot_up(t, send)

    def _boot_up(self, t: float, send: bool = True) -> None:
        self.nmt_state = 0
        if send:
            self.send(o.HEARTBEAT_BASE + self.id, b"\x00")
        self.nmt_state = 127
        self._next_heartbeat = t
        self.events.append((t, "boot-up"))

    def schedule(self, fault: DriveSideFault) -> None:
        self._faults.append(fault)
        self._faults.sort(key=lambda f: f.at_s)

    # ------------------------------------------------------------------ parameters
    def param(self, index: int, subindex: int = 0) -> int:
        key = (index, subindex)
        value = self._cache.get(key)
        if value is None:
            obj = self.node._find_object(index, subindex)
            raw = self.node.data_store.get(index, {}).get(subindex)
            if raw is not None:
                value = obj.decode_raw(raw)
            else:
                value = obj.value if obj.value is not None else (obj.default or 0)
            self._cache[key] = value
        return value

    def _on_read(self, index: int, subindex: int, od) -> int | None:
        value = self._dynamic.get(index)
        return None if value is None else value()

    def _on_write(self, index: int, subindex: int, od, data: bytes) -> None:
        """Checks a real drive makes before it takes a value (raise = SDO abort)."""
        code = self._refuse.get((index, subindex))
        if code is not None:
            raise SdoAbortedError(code)
        value = od.decode_raw(data)
        if od.min is not None and value < od.min or od.max is not None and value > od.max:
            raise SdoAbortedError(0x06090030)
        if index == o.MODES_OF_OPERATION and value not in (0, o.MODE_CSP):
            raise SdoAbortedError(0x06090030)
        if 0x1600 <= index <= 0x17FF or 0x1A00 <= index <= 0x1BFF:
            self._check_mapping(index, subindex, value)
        if o.INTERPOLATION_TIME_PERIOD == index and subindex == 2 and not -6 <= value <= -1:
            raise SdoAbortedError(0x06090030)
        if self._fixed_mapping and (0x1600 <= index <= 0x17FF or 0x1A00 <= index <= 0x1BFF):
            raise _Ignored
        self._cache[(index, subindex)] = value
        if index == o.CONTROLWORD:
            self._on_controlword(value)
        elif index == o.TARGET_POSITION:
            self.target = value
        elif index == o.HEARTBEAT_PRODUCER:
            self._next_heartbeat = self.now
        elif 0x1400 <= index <= 0x1BFF:
            self._pdo_dirty = True

    def _check_mapping(self, index: int, subindex: int, value: int) -> None:
        comm = index - 0x200
        if not self.param(comm, 1) & 0x80000000:
            raise SdoAbortedError(0x06010000)  # mapping changes need the PDO invalid first
        if subindex == 0:
            bits = 0
            for k in range(1, value + 1):
                bits += self.param(index, k) & 0xFF
            if bits > 64:
                raise SdoAbortedError(0x06040042)
            return
        if value == 0:
            return
        obj_index, obj_sub, length = value >> 16, (value >> 8) & 0xFF, value & 0xFF
        try:
            obj = self.node._find_object(obj_index, obj_sub)
        except SdoAbortedError:
            raise SdoAbortedError(0x06020000) from None
        if not obj.pdo_mappable:
            raise SdoAbortedError(0x06040041)
        if len(obj) != length:
            raise SdoAbortedError(0x06040043)

    # ------------------------------------------------------------------ PDO layout
    def _compile_pdos(self) -> None:
        def layout(comm: int, mapping: int) -> _Pdo:
            cob = self.param(comm, 1)
            entries, size = [], 0
            for k in range(1, self.param(mapping, 0) + 1):
                entry = self.param(mapping, k)
                index, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
                try:
                    obj = self.node._find_object(index, sub)
                except SdoAbortedError:
                    continue  # half-written mapping: not used until it is valid
                signed = obj.data_type in (
                    canopen.objectdictionary.INTEGER8,
                    canopen.objectdictionary.INTEGER16,
                    canopen.objectdictionary.INTEGER32,
                )
                entries.append((index, sub, _INT_FORMATS[(signed, bits)]))
                size += bits // 8
            return _Pdo(cob & 0x7FF, not cob & 0x80000000, self.param(comm, 2), entries, size)

        self.rpdos = [layout(0x1400 + n, 0x1600 + n) for n in range(2)]
        self.tpdos = [layout(0x1800 + n, 0x1A00 + n) for n in range(2)]
        self._rpdo_by_cob = {p.cob_id: p for p in self.rpdos if p.valid}
        self._pdo_dirty = False

    # ------------------------------------------------------------------ bus side
    def send(self, can_id: int, data: bytes) -> None:
        if self._silent or self.send_frame is None:
            return
        self.send_frame(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    def receive(self, can_id: int, data: bytes) -> None:
        """One frame from the bus (SYNC and NMT are handled by :class:`SimulatedDrives`)."""
        if can_id == o.SDO_RX_BASE + self.id:
            if self.nmt_state != 4:
                self.node.sdo.on_request(can_id, data, self.now)
                if self._pdo_dirty:
                    self._compile_pdos()
            return
        if self.nmt_state == 5 and can_id in self._rpdo_by_cob:
            self._rpdo_buffer[can_id] = bytes(data)

    def nmt(self, command: int, t: float) -> None:
        if command == o.NMT_START and self.nmt_state in (127, 4):
            self.nmt_state = 5
        elif command == o.NMT_STOP:
            self.nmt_state = 4
        elif command == o.NMT_PRE_OPERATIONAL:
            self.nmt_state = 127
        elif command == o.NMT_RESET_NODE:
            self._boot(t)
            return
        elif command == o.NMT_RESET_COMMUNICATION:
            for index in [i for i in self.node.data_store if 0x1000 <= i <= 0x1FFF]:
                if index != o.IDENTITY:
                    del self.node.data_store[index]
            self._cache = {k: v for k, v in self._cache.items() if not 0x1000 <= k[0] <= 0x1FFF}
            self._compile_pdos()
            self._boot_up(t)
            return
        self.events.append((t, f"NMT {o.NMT_STATE_NAMES.get(self.nmt_state)}"))

    def on_sync(self, t: float) -> None:
        self._last_sync = t
        self._sync_count += 1
        if self.nmt_state != 5:
            return
        for cob, data in self._rpdo_buffer.items():  # synchronous RPDOs act at the SYNC
            self._apply_rpdo(self._rpdo_by_cob[cob], data)
        self._rpdo_buffer.clear()
        period = self.interpolation_period_s()
        self.axis.on_sync(
            period, float(self.param(o.MAX_PROFILE_VELOCITY)), float(self.param(o.MAX_ACCELERATION))
        )
        self._last_motion = t
        self._supervise(t)
        self._send_tpdos()
        self._motion(period)

    def interpolation_period_s(self) -> float:
        return self.param(o.INTERPOLATION_TIME_PERIOD, 1) * 10.0 ** self.param(
            o.INTERPOLATION_TIME_PERIOD, 2
        )

    def _apply_rpdo(self, pdo: _Pdo, data: bytes) -> None:
        if len(data) < pdo.size:
            self._fault(0x8210, self.now)
            return
        offset = 0
        controlword = None
        for index, sub, fmt in pdo.entries:
            (value,) = struct.unpack_from(fmt, data, offset)
            offset += struct.calcsize(fmt)
            if index == o.CONTROLWORD:
                controlword = value
            elif index == o.TARGET_POSITION:
                self.target = value
            elif index == o.VELOCITY_OFFSET:
                self.velocity_offset = value
            else:
                self.node.set_data(index, sub, struct.pack(fmt, value))
        if controlword is not None:
            self._on_controlword(controlword)

    def _send_tpdos(self) -> None:
        drop = self._tpdo_drop is None or self._tpdo_drop > 0
        if drop and self._tpdo_drop is not None:
            self._tpdo_drop -= 1
        for pdo in self.tpdos:
            if not pdo.valid or not 1 <= pdo.trans_type <= 240:
                continue
            if self._sync_count % pdo.trans_type:
                continue
            values = []
            for index, sub, _fmt in pdo.entries:
                value = self._on_read(index, sub, None)
                if value is None:
                    obj = self.node._find_object(index, sub)
                    value = obj.decode_raw(self.node.get_data(index, sub))
                values.append(value)
            data = struct.pack("<" + "".join(f[1] for _, _, f in pdo.entries), *values)
            if drop:
                continue
            if self._tpdo_delay:
                self._late.append((self._sync_count + self._tpdo_delay, pdo.cob_id, data))
            else:
                self.send(pdo.cob_id, data)
        while self._late and self._late[0][0] <= self._sync_count:
            _, cob, data = self._late.popleft()
            self.send(cob, data)

    # ------------------------------------------------------------------ CiA 402
    def statusword(self) -> int:
        word = STATUS_PATTERN[self.state][0] if self.state in STATUS_PATTERN else 0
        if self.state is not State.NOT_READY_TO_SWITCH_ON:
            word |= SW_VOLTAGE_ENABLED
        word |= SW_REMOTE
        if self.state is State.OPERATION_ENABLED and self.param(o.MODES_OF_OPERATION) == 8:
            word |= SW_DRIVE_FOLLOWS
            if abs(self.target - self.axis.sample()[0]) <= self._window():
                word |= SW_TARGET_REACHED
        if self._limited:
            word |= SW_INTERNAL_LIMIT
        if self._fe_since is not None:
            word |= SW_FOLLOWING_ERROR
        return word

    def _window(self) -> float:
        window = self.param(o.FOLLOWING_ERROR_WINDOW)
        return math.inf if window == 0xFFFFFFFF else float(window)

    def _run(self, command: Command) -> bool:
        transition = find_transition(self.state, command)
        if transition is None:
            return False
        if transition.number == 16 and not 5 <= self.param(o.QUICK_STOP_OPTION) <= 8:
            return False
        self.state = transition.target
        self.events.append((self.now, f"{transition.number}: {transition.target.value}"))
        if self.state is State.OPERATION_ENABLED:
            self.demand = self.axis.sample()[0]
            self.demand_velocity = 0.0
            self._fe_since = None
        elif self.state is State.QUICK_STOP_ACTIVE and self.param(o.QUICK_STOP_OPTION) == 0:
            self._run(Command.QUICK_STOP_DONE)
        elif self.state is State.FAULT_REACTION_ACTIVE and self.param(o.FAULT_REACTION_OPTION) == 0:
            self._run(Command.FAULT_REACTION_DONE)
        self.axis.command(self.demand, 0.0, self.state in POWERED)
        return True

    def _on_controlword(self, controlword: int) -> None:
        rising_reset = controlword & 0x80 and not self.controlword & 0x80
        self.controlword = controlword
        if rising_reset and self.state is State.FAULT:
            self.error_code = self.error_register = 0
            self._run(Command.FAULT_RESET)
            self.send(o.EMCY_BASE + self.id, bytes(8))  # error reset
            return
        command = command_of(controlword)
        if self._run(command) and self.state is State.SWITCHED_ON:
            self._run(command)  # "switch on + enable operation": 3 then 4

    def _fault(self, code: int, t: float) -> None:
        if self.state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            return
        self.error_code = code
        self.error_register = 0x01 | {0x2: 0x02, 0x3: 0x04, 0x4: 0x08, 0x8: 0x10}.get(
            code >> 12, 0x80 if code >= 0xFF00 else 0
        )
        self.send(o.EMCY_BASE + self.id, struct.pack("<HB5s", code, self.error_register, bytes(5)))
        self.events.append((t, f"fault 0x{code:04X}"))
        self._run(Command.FAULT_EVENT)

    def _supervise(self, t: float) -> None:
        plant_fault = getattr(self.axis, "fault_code", None)
        if self.state is State.OPERATION_ENABLED and plant_fault is not None and plant_fault():
            self._fault(plant_fault(), t)  # the plant's own drive model tripped
        position = self.axis.sample()[0]
        self.following_error = self.demand - position
        if self.state is State.OPERATION_ENABLED and abs(self.following_error) > self._window():
            if self._fe_since is None:
                self._fe_since = t
            if t - self._fe_since >= self.param(o.FOLLOWING_ERROR_TIMEOUT) * 1e-3 - 1e-9:
                self._fault(0x8611, t)
        else:
            self._fe_since = None

    def _motion(self, period: float) -> None:
        """Demand for the coming period: CSP target (limited) or a stopping ramp."""
        state = self.state
        if state is State.OPERATION_ENABLED and self.param(o.MODES_OF_OPERATION) == o.MODE_CSP:
            lo = self.param(o.SOFTWARE_POSITION_LIMIT, 1)
            hi = self.param(o.SOFTWARE_POSITION_LIMIT, 2)
            target = float(self.target)
            self._limited = lo < hi and not lo <= target <= hi
            if self._limited:
                target = min(max(target, lo), hi)
            self.demand_velocity = (target - self.demand) / period
            self.demand = target
            self.axis.command(target, float(self.velocity_offset), True)
        elif state in (State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE):
            decel = float(self.param(o.QUICK_STOP_DECELERATION)) * period
            v = self.demand_velocity
            v = 0.0 if abs(v) <= decel else v - math.copysign(decel, v)
            self.demand_velocity = v
            self.demand += v * period
            self.axis.command(self.demand, v, True)
            if v == 0.0:
                done = state is State.QUICK_STOP_ACTIVE
                if done and 1 <= self.param(o.QUICK_STOP_OPTION) <= 4:
                    self._run(Command.QUICK_STOP_DONE)
                elif not done:
                    self._run(Command.FAULT_REACTION_DONE)
        else:  # not enabled, or enabled in a mode this drive does not run: hold
            self.demand = self.axis.sample()[0]
            self.demand_velocity = 0.0
            self.axis.command(self.demand, 0.0, state is State.OPERATION_ENABLED)

    # ------------------------------------------------------------------ time
    def tick(self, t: float) -> None:
        """Time-driven duties at drive time ``t``: injected faults, heartbeat, watchdog."""
        if t < self.now:  # a new time base (thread -> pumped): restart the schedules
            self._next_heartbeat = t
            self._last_sync = None if self._last_sync is None else t
            self._last_motion = t
        self.now = t
        while self._faults and self._faults[0].at_s <= t + 1e-12:
            self._inject(self._faults.pop(0), t)
        watchdog = self.param(0x2000) * 1e-3
        if (
            watchdog > 0
            and self.state is State.OPERATION_ENABLED
            and self._last_sync is not None
            and t - self._last_sync > watchdog
        ):
            self._fault(0x8130, t)
        if self.state in (State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE):
            period = self.interpolation_period_s()
            if t - self._last_motion > 2 * period:  # no SYNC: ramp on the drive's own clock
                self._last_motion = t
                self.axis.on_sync(
                    period,
                    float(self.param(o.MAX_PROFILE_VELOCITY)),
                    float(self.param(o.MAX_ACCELERATION)),
                )
                self._motion(period)
        heartbeat = self.param(o.HEARTBEAT_PRODUCER) * 1e-3
        if heartbeat > 0 and self.nmt_state != 0 and t >= self._next_heartbeat - 1e-12:
            if not self._no_heartbeat:
                self.send(o.HEARTBEAT_BASE + self.id, bytes([self.nmt_state]))
            while self._next_heartbeat <= t + 1e-12:
                self._next_heartbeat += heartbeat

    def _inject(self, fault: DriveSideFault, t: float) -> None:
        self.events.append((t, f"injected {type(fault).__name__}"))
        if isinstance(fault, DriveFault):
            self._fault(fault.emcy_code, t)
        elif isinstance(fault, HeartbeatStop):
            self._no_heartbeat = True
        elif isinstance(fault, NodeSilent):
            self._silent = True
        elif isinstance(fault, TpdoDrop):
            self._tpdo_drop = fault.count
        elif isinstance(fault, TpdoLate):
            self._tpdo_delay = fault.delay_cycles
        elif isinstance(fault, NodeReboot):
            self._boot(t)


class _Ignored(Exception):
    """A write a fixed-mapping drive acknowledges but does not apply."""


def _store_unless_ignored(set_data):
    def wrapper(index, subindex, data, check_writable=False):
        try:
            set_data(index, subindex, data, check_writable)
        except _Ignored:
            pass

    return wrapper


class SimulatedDrives:
    """Drives sharing one python-can bus: pumped (``pump(t)``) or on a thread."""

    def __init__(self, bus: can.BusABC, drives: list[SimulatedDrive], faults=()):
        self.bus = bus
        self.drives = {d.id: d for d in drives}
        for drive in drives:
            drive.send_frame = self._send
        for fault in faults:
            self.drives[fault.node_id].schedule(fault)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.RLock()
        self._clock = time.monotonic
        self.now = 0.0

    def _send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg)
        except can.CanError:
            pass  # a drive whose frame is lost: the master sees it missing

    def start(self, t: float = 0.0) -> None:
        """Boot-up messages of every drive (power on)."""
        for drive in self.drives.values():
            drive.now = t
            drive._boot_up(t)

    def dispatch(self, msg: can.Message, t: float) -> None:
        if msg.is_error_frame or msg.is_remote_frame:
            return
        can_id, data = msg.arbitration_id, bytes(msg.data)
        if can_id == o.NMT_COB and len(data) >= 2:
            for drive in self.drives.values():
                if data[1] in (0, drive.id):
                    drive.nmt(data[0], t)
        elif can_id == o.SYNC_COB:
            for drive in self.drives.values():
                drive.on_sync(t)
        else:
            for drive in self.drives.values():
                drive.receive(can_id, data)

    def pump(self, t: float) -> None:
        """Simulated-time step: faults / heartbeats due at ``t``, then every frame on the bus,
        answered before this returns (the virtual bus delivers on send)."""
        self.now = t
        for drive in self.drives.values():
            drive.tick(t)
        while (msg := self.bus.recv(0.0)) is not None:
            self.dispatch(msg, t)

    # ------------------------------------------------------------------ threaded mode
    def start_thread(self, clock=None, realtime: bool = False, delivered: bool = False) -> None:
        """Serve the bus from a thread; ``clock()`` gives drive time (default: seconds since
        this call, wall clock). ``realtime``: SCHED_FIFO for that thread where the OS allows
        it (the drives stand in for hardware with its own processor). ``delivered``: the bus
        hands every frame to :meth:`deliver` in the sender's thread
        (:meth:`.loopback.LoopbackCanServer.attach`); the thread only ticks the drives'
        timers, every millisecond."""
        if self._thread is not None:
            return
        t0 = time.monotonic()
        clock = self._clock = clock or (lambda: time.monotonic() - t0)
        self._stop.clear()

        def serve() -> None:
            if realtime:
                with contextlib.suppress(AttributeError, OSError):
                    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(40))
            while not self._stop.is_set():
                if delivered:
                    self._stop.wait(0.001)
                    with self._lock:
                        self._tick(clock())
                    continue
                msg = self.bus.recv(0.001)
                t = clock()
                self._tick(t)
                if msg is not None:
                    self.dispatch(msg, t)

        self._thread = threading.Thread(target=serve, name="sim-drives", daemon=True)
        self._thread.start()

    def _tick(self, t: float) -> None:
        self.now = t
        for drive in self.drives.values():
            drive.tick(t)

    def deliver(self, msg: can.Message) -> None:
        """A frame handed over by the bus in the sender's thread, as soon as it is sent:
        timers due, then the frame (under the drives' lock: several senders, the ticks).
        Before :meth:`start_thread` and after :meth:`stop_thread` a frame finds the drives
        unpowered and is ignored."""
        with self._lock:
            if self._thread is None:
                return
            t = self._clock()
            self._tick(t)
            self.dispatch(msg, t)

    def stop_thread(self) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join(2.0)
            self._thread = None

    def close(self) -> None:
        self.stop_thread()
        self.bus.shutdown()


def main(argv: list[str] | None = None) -> int:
    """Drives in their own process (the second-process test, the benchmark): serve until
    SIGTERM. ``--serve``: host the bus here on loopback (the master connects with
    ``{interface: remote, channel: URL}``, URL printed and in the ready file); else attach to
    the bus ``--interface`` / ``--channel`` names."""
    parser = argparse.ArgumentParser(description="simulated CiA 402 drives on a CAN bus")
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument(
        "--serve",
        metavar="HOST:PORT",
        help="serve the bus on this loopback address (port 0: ephemeral), e.g. 127.0.0.1:0",
    )
    where.add_argument("--interface", help="attach to a python-can interface (with --channel)")
    parser.add_argument("--channel")
    parser.add_argument("--bitrate", type=int, default=1_000_000)
    parser.add_argument("--port", type=int, help="the interface's port option, if it has one")
    parser.add_argument(
        "--allow-off-host", action="store_true", help="allow udp_multicast (leaves the machine)"
    )
    parser.add_argument("--nodes", required=True, help="comma-separated node ids")
    parser.add_argument("--positions", help="comma-separated start positions (counts)")
    parser.add_argument("--faults", default="[]", help="JSON list of {kind, ...}")
    parser.add_argument("--ready-file", help="written once the bus is open: its bus options")
    parser.add_argument("--realtime", action="store_true", help="SCHED_FIFO where allowed")
    args = parser.parse_args(argv)
    from .faults import DriveFault as _DF
    from .loopback import LoopbackCanServer, serve_address
    from .options import BusOptions

    kinds = {
        "drive_fault": _DF,
        "heartbeat_stop": HeartbeatStop,
        "node_silent": NodeSilent,
        "tpdo_drop": TpdoDrop,
        "tpdo_late": TpdoLate,
        "reboot": NodeReboot,
    }
    faults = [kinds[f.pop("kind")](**f) for f in json.loads(args.faults)]
    server = None
    try:
        if args.serve:  # frames handed to the drives in the connection's thread
            server = LoopbackCanServer(*serve_address(f"ws://{args.serve}/"), args.realtime)
            bus = server.attach(lambda msg: drives.deliver(msg))
            served = server.bus_options()
        else:
            extra = {"port": args.port} if args.port else {}
            opt = BusOptions.model_validate(
                {"interface": args.interface, "channel": args.channel, "bitrate": args.bitrate,
                 "allow_off_host": args.allow_off_host, **extra}
            )  # fmt: skip
            bus, served = can.Bus(**opt.can_kwargs()), opt.can_kwargs()
    except ValidationError as exc:
        parser.error(exc.errors()[0]["msg"].removeprefix("Value error, "))
    except (ValueError, OSError) as exc:
        parser.error(str(exc))
    nodes = [int(n) for n in args.nodes.split(",")]
    start = [float(c) for c in args.positions.split(",")] if args.positions else [0.0] * len(nodes)
    drives = SimulatedDrives(
        bus,
        [SimulatedDrive(n, FollowerAxis(c)) for n, c in zip(nodes, start, strict=True)],
        faults,
    )
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    drives.start_thread(realtime=args.realtime, delivered=server is not None)
    print(f"simdrive: nodes {args.nodes} on {served['interface']}:{served['channel']}", flush=True)
    if args.ready_file:
        write_json_atomic(args.ready_file, served)
    try:
        while not stop.wait(0.1):
            pass
    except KeyboardInterrupt:
        pass
    drives.close()
    if server is not None:
        server.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
