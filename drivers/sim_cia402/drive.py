"""One simulated CiA 402 servo drive in cyclic synchronous position mode (CSP), as it meets
the CAN bus: CiA 301 NMT with boot-up and a heartbeat producer on the drive's own clock, an
SDO server (expedited and segmented transfers) on its object dictionary, PDOs configured by
the DS301 mapping procedure and acted on at SYNC, EMCY, the CiA 402 power state machine
(:mod:`.cia402`, transitions by number) with quick-stop and fault-reaction ramps, CSP
interpolation within the software position limits (0x607D), following-error supervision
(0x6065 / 0x6066), a SYNC-loss watchdog (0x2000) and its staged faults.

The object dictionary's layout, types, access rights and defaults come from the drive's EDS
(``canopen.import_od``: only the dictionary, the protocol is this module's). Units on the
drive side are encoder counts, counts/s and counts/s² (motor side), times in ms.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from canopen import objectdictionary as od_types

from . import cia301 as c
from .cia402 import (
    FAULT_RESET_BIT,
    STATE_BITS,
    SW_CSP_FOLLOWING_ERROR,
    SW_CSP_FOLLOWS,
    SW_INTERNAL_LIMIT,
    SW_REMOTE,
    SW_TARGET_REACHED,
    SW_VOLTAGE_ENABLED,
    TORQUE_ON,
    Event,
    PowerState,
    command_in,
    transition,
)
from .sdo import Abort, SdoServer


class Axis(Protocol):
    """What a drive moves (motor side, counts)."""

    def on_sync(self, period_s: float, max_velocity: float, max_acceleration: float) -> None:
        """The interpolation period ending at this SYNC has passed."""

    def sample(self) -> tuple[float, float]:
        """(position counts, velocity counts/s) now."""

    def command(self, demand: float, velocity: float, powered: bool) -> None:
        """Position demand (+ velocity offset) for the coming period; ``powered`` False =
        torque off, brake holds."""


@dataclass
class _Pdo:
    cob_id: int
    valid: bool
    transmission: int
    entries: list[tuple[int, int, str]]  # (index, subindex, struct code)
    size: int  # bytes
    event_ms: int = 0
    last: bytes | None = None  # what was sent last (transmission type 0: on change)
    due_t: float = 0.0  # next event-timer transmission


_STRUCT = {  # (signed, bits) -> struct code
    (False, 8): "B", (True, 8): "b", (False, 16): "H", (True, 16): "h",
    (False, 32): "I", (True, 32): "i",
}  # fmt: skip
_SIGNED = {od_types.INTEGER8, od_types.INTEGER16, od_types.INTEGER32}


class Cia402Drive:
    """Node ``node_id`` moving ``axis``; frames go out through ``send(can_id, data)``, what
    it was sent is reported to ``record(entry)``.

    ``identity``: (vendor id, product code) reported instead of the EDS's; ``refuse``:
    ``{(index, subindex): abort code}`` writes it rejects; ``fixed_mapping``: PDO mapping
    writes are acknowledged but not applied."""

    def __init__(
        self,
        node_id: int,
        axis: Axis,
        dictionary: od_types.ObjectDictionary,
        send: Callable[[int, bytes], None],
        record: Callable[[dict], None] = lambda entry: None,
        identity: tuple[int, int] | None = None,
        refuse: dict[tuple[int, int], int] | None = None,
        fixed_mapping: bool = False,
    ):
        self.id = node_id
        self.axis = axis
        self.od = dictionary
        self._send = send
        self._record = record
        self._identity = identity
        self._refuse = dict(refuse or {})
        self._fixed_mapping = fixed_mapping
        self.now = 0.0
        #: (drive time, transition number, state entered): the state machine's history
        self.transitions: list[tuple[float, int, PowerState]] = []
        self.silent = False  # drive_silent: sends nothing, still listens
        self.no_heartbeat = False  # heartbeat_loss
        self.tpdo_drop: int | None = 0  # tpdo_drop: SYNCs whose TPDOs are lost (None: all)
        self.tpdo_delay = 0  # tpdo_late: TPDOs go out this many SYNCs late
        self._late: deque[tuple[int, int, bytes]] = deque()
        self._dynamic: dict[int, Callable[[], int]] = {
            c.STATUSWORD: self.statusword,
            c.POSITION_ACTUAL: lambda: int(round(self.axis.sample()[0])),
            c.VELOCITY_ACTUAL: lambda: int(round(self.axis.sample()[1])),
            c.POSITION_DEMAND: lambda: int(round(self._demand())),
            c.FOLLOWING_ERROR_ACTUAL: lambda: int(round(self.following_error)),
            c.MODES_DISPLAY: lambda: self.value(c.MODES_OF_OPERATION),
            c.ERROR_CODE: lambda: self.error_code,
            c.ERROR_REGISTER: lambda: self.error_register,
            c.CONTROLWORD: lambda: self.controlword,
            c.TARGET_POSITION: lambda: self.target,
            c.VELOCITY_OFFSET: lambda: self.velocity_offset,
        }
        self._sync_watchdog = c.SYNC_LOSS_TIMEOUT in dictionary
        self.sdo = SdoServer(
            node_id, self._read, self._write, self._emit, self._object, self._aborted
        )
        self.power_on(0.0, announce=False)

    # ================================================================ power, NMT
    def power_on(self, t: float, announce: bool = True) -> None:
        """Power on / NMT reset node: the whole dictionary back to the EDS, the 402 state
        machine through 0 and 1 to SWITCH ON DISABLED, torque off, then boot-up."""
        torque_was_on = getattr(self, "state", PowerState.START) in TORQUE_ON
        self.now = t
        self._values: dict[tuple[int, int], int | str | bytes] = {}
        self._defaults: dict[tuple[int, int], int | str | bytes] = {}
        if self._identity is not None:  # what this drive reports instead of the EDS
            self._defaults[(c.IDENTITY, 1)], self._defaults[(c.IDENTITY, 2)] = self._identity
        self.state = PowerState.START
        self.controlword = 0
        self.target = 0
        self.velocity_offset = 0
        self.demand: float | None = None
        self.demand_velocity = 0.0
        self.error_code = 0
        self.error_register = 0
        self.following_error = 0.0
        self._fe_since: float | None = None
        self._limited = False
        self._last_sync: float | None = None
        self._last_motion = t
        self._run(Event.POWERED_UP)
        self._run(Event.INITIALISED)
        if torque_was_on:  # a reset under way: the brake drops in
            self.axis.command(self.axis.sample()[0], 0.0, False)
        self.reset_communication(t, announce)

    def boot_up(self, t: float) -> None:
        """The boot-up message of a drive that has just been powered (heartbeats follow)."""
        self.now = t
        self._emit(c.HEARTBEAT + self.id, b"\x00")
        self._next_heartbeat = t

    def reset_communication(self, t: float, announce: bool = True) -> None:
        """NMT reset communication: the communication objects (0x1000-0x1FFF) back to the
        EDS, the PDOs as the EDS maps them, boot-up, pre-operational."""
        for key in [k for k in self._values if 0x1000 <= k[0] <= 0x1FFF]:
            del self._values[key]
        self.sdo.reset()
        self._rpdo_buffer: dict[int, bytes] = {}
        self._late.clear()
        self._sync_count = 0
        self._sync_id = int(self.value(0x1005)) & 0x7FF
        self._compile_pdos()
        self.nmt_state = c.BOOT_UP
        if announce:
            self._emit(c.HEARTBEAT + self.id, b"\x00")
        self.nmt_state = c.PRE_OPERATIONAL
        self._next_heartbeat = t

    def on_nmt(self, command: int, t: float) -> None:
        self.now = t
        self._record({"t": t, "node": self.id, "kind": "nmt", "command": command,
                      "name": c.NMT_COMMANDS.get(command, f"0x{command:02X}")})  # fmt: skip
        if command == 0x81:
            self.power_on(t)
        elif command == 0x82:
            self.reset_communication(t)
        elif command == 0x01 and self.nmt_state in (c.PRE_OPERATIONAL, c.STOPPED):
            self.nmt_state = c.OPERATIONAL
        elif command == 0x02:
            self.nmt_state = c.STOPPED
        elif command == 0x80 and self.nmt_state in (c.OPERATIONAL, c.STOPPED):
            self.nmt_state = c.PRE_OPERATIONAL

    # ================================================================ dictionary
    def _object(self, index: int, subindex: int) -> od_types.ODVariable:
        if index not in self.od:
            raise Abort(c.ABORT_NO_OBJECT)
        obj = self.od[index]
        if not isinstance(obj, od_types.ODVariable):
            if subindex not in obj:
                raise Abort(c.ABORT_NO_SUBINDEX)
            obj = obj[subindex]
        elif subindex != 0:
            raise Abort(c.ABORT_NO_SUBINDEX)
        return obj

    def value(self, index: int, subindex: int = 0):
        """An object's value as the drive holds it (the EDS default until written). On the
        cyclic path: looked up in dictionaries only, the EDS default memoised."""
        key = (index, subindex)
        try:
            return self._values[key]
        except KeyError:
            pass
        getter = self._dynamic.get(index)
        if getter is not None:
            return getter()
        try:
            return self._defaults[key]
        except KeyError:
            obj = self._object(index, subindex)
            value = obj.value if obj.value is not None else obj.default
            value = self._defaults[key] = 0 if value is None else value
            return value

    def _read(self, index: int, subindex: int) -> bytes:
        obj = self._object(index, subindex)
        if not obj.readable:
            raise Abort(c.ABORT_WRITE_ONLY)
        return obj.encode_raw(self.value(index, subindex))

    def _write(self, index: int, subindex: int, data: bytes) -> None:
        """A value arriving by SDO: the checks a drive makes, then the effect."""
        obj = self._object(index, subindex)
        if not obj.writable:
            raise Abort(c.ABORT_READ_ONLY)
        if obj.data_type in od_types.NUMBER_TYPES:
            bits = len(obj)
            if 8 * len(data) != bits:
                raise Abort(c.ABORT_LENGTH_HIGH if 8 * len(data) > bits else c.ABORT_LENGTH_LOW)
        code = self._refuse.get((index, subindex))
        if code is not None:
            raise Abort(code)
        value = obj.decode_raw(data)
        if obj.max is not None and value > obj.max:
            raise Abort(c.ABORT_VALUE_HIGH)
        if obj.min is not None and value < obj.min:
            raise Abort(c.ABORT_VALUE_LOW)
        if c.is_pdo_mapping(index):
            if self._fixed_mapping:
                return  # acknowledged, not applied
            self._check_mapping_write(index, subindex, value)
        elif c.is_pdo_comm(index):
            self._check_comm_write(index, subindex, value)
        elif index == c.MODES_OF_OPERATION and value != 0:
            supported = int(self.value(0x6502))
            if not 1 <= value <= 32 or not supported >> (value - 1) & 1:
                raise Abort(c.ABORT_VALUE_RANGE)
        self._record({"t": self.now, "node": self.id, "kind": "sdo_write", "index": index,
                      "subindex": subindex, "value": value})  # fmt: skip
        self.apply(index, subindex, value)
        if c.is_pdo_mapping(index) or c.is_pdo_comm(index):
            self._compile_pdos()

    def apply(self, index: int, subindex: int, value) -> None:
        """Take a value (checked by SDO, or arriving in an RPDO)."""
        if index == c.CONTROLWORD:
            self._on_controlword(int(value))
        elif index == c.TARGET_POSITION:
            self.target = int(value)
        elif index == c.VELOCITY_OFFSET:
            self.velocity_offset = int(value)
        elif index in self._dynamic:
            return  # a value the drive computes: written values are not kept
        else:
            self._values[(index, subindex)] = value
            if index == c.HEARTBEAT_TIME:
                self._next_heartbeat = self.now
            elif index == 0x1005:
                self._sync_id = int(value) & 0x7FF

    # ================================================================ PDO configuration
    def _check_comm_write(self, index: int, subindex: int, value: int) -> None:
        """DS301: a valid PDO's COB-ID is not changed (invalidate it first); transmission
        types 241-251 are reserved (252/253, RTR only, for TPDOs)."""
        receive = index < c.TPDO_COMM
        if subindex == 1:
            old = int(self.value(index, 1))
            both_valid = not old & c.PDO_INVALID and not value & c.PDO_INVALID
            if both_valid and (old & 0x1FFFFFFF) != (value & 0x1FFFFFFF):
                raise Abort(c.ABORT_VALUE_RANGE)
            if not value & c.PDO_INVALID and value & 0x20000000:
                raise Abort(c.ABORT_VALUE_RANGE)  # 29-bit identifiers: not on this drive
        elif subindex == 2:
            allowed = value <= 240 or value >= 254 or (not receive and value >= 252)
            if not allowed:
                raise Abort(c.ABORT_VALUE_RANGE)

    def _check_mapping_write(self, index: int, subindex: int, value: int) -> None:
        """DS301's mapping procedure: the PDO made invalid, its mapping disabled (sub-index 0
        = 0), the entries written, then sub-index 0 = their number, each entry an existing,
        mappable object of the right length and direction, 64 bits at most."""
        comm = index - 0x200
        if not int(self.value(comm, 1)) & c.PDO_INVALID:
            raise Abort(c.ABORT_UNSUPPORTED_ACCESS)
        receive = index < c.TPDO_MAP
        if subindex == 0:
            bits = 0
            for k in range(1, value + 1):
                entry = int(self.value(index, k))
                bits += self._mappable(entry, receive)
            if bits > 64:
                raise Abort(c.ABORT_PDO_LENGTH)
            return
        if int(self.value(index, 0)) != 0:
            raise Abort(c.ABORT_UNSUPPORTED_ACCESS)
        if value:
            self._mappable(value, receive)

    def _mappable(self, entry: int, receive: bool) -> int:
        """The bit length of mapping entry ``entry`` (index << 16 | sub << 8 | bits)."""
        index, subindex, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
        obj = self._object(index, subindex)
        usable = obj.writable if receive else obj.readable
        if not obj.pdo_mappable or not usable or len(obj) != bits:
            raise Abort(c.ABORT_NOT_MAPPABLE)
        return bits

    def _compile_pdos(self) -> None:
        def layout(comm: int, mapping: int) -> _Pdo:
            cob = int(self.value(comm, 1))
            entries, size = [], 0
            for k in range(1, int(self.value(mapping, 0)) + 1):
                entry = int(self.value(mapping, k))
                index, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
                try:
                    obj = self._object(index, sub)
                except Abort:
                    continue
                entries.append((index, sub, _STRUCT[(obj.data_type in _SIGNED, bits)]))
                size += bits // 8
            event = int(self.value(comm, 5)) if 5 in self.od[comm] else 0
            return _Pdo(cob & 0x7FF, not cob & c.PDO_INVALID, int(self.value(comm, 2)),
                        entries, size, event)  # fmt: skip

        self.rpdos = [layout(c.RPDO_COMM + n, c.RPDO_MAP + n) for n in range(4)
                      if c.RPDO_COMM + n in self.od]  # fmt: skip
        self.tpdos = [layout(c.TPDO_COMM + n, c.TPDO_MAP + n) for n in range(4)
                      if c.TPDO_COMM + n in self.od]  # fmt: skip
        self._rpdo_by_cob = {p.cob_id: p for p in self.rpdos if p.valid}
        self._timed_tpdos = [
            p for p in self.tpdos if p.valid and p.transmission >= 254 and p.event_ms
        ]

    # ================================================================ frames
    def _emit(self, can_id: int, data: bytes) -> None:
        if not self.silent:
            self._send(can_id, data)

    def on_frame(self, can_id: int, data: bytes, t: float) -> bool:
        """A frame from the bus (NMT is dispatched by the bus side); True for a SYNC."""
        self.now = t
        if can_id == self._sync_id:
            self.on_sync(t)
            return True
        if can_id == c.SDO_RX + self.id:
            if self.nmt_state in (c.PRE_OPERATIONAL, c.OPERATIONAL):
                self.sdo.on_request(data)
        elif self.nmt_state == c.OPERATIONAL and can_id in self._rpdo_by_cob:
            pdo = self._rpdo_by_cob[can_id]
            if pdo.transmission <= 240:
                self._rpdo_buffer[can_id] = data  # synchronous: acts at the next SYNC
            else:
                self._apply_rpdo(pdo, data)
        return False

    def _aborted(self, index: int, subindex: int, code: int) -> None:
        self._record({"t": self.now, "node": self.id, "kind": "sdo_abort", "index": index,
                      "subindex": subindex, "abort": code})  # fmt: skip

    def _apply_rpdo(self, pdo: _Pdo, data: bytes) -> None:
        if len(data) < pdo.size:
            self._emcy(c.EMCY_PDO_LENGTH)  # DS301: not processed
            return
        offset = 0
        controlword = None
        for index, sub, code in pdo.entries:
            (value,) = struct.unpack_from("<" + code, data, offset)
            offset += struct.calcsize(code)
            if index == c.CONTROLWORD:
                controlword = value  # acted on last: the targets of this PDO first
            else:
                self.apply(index, sub, value)
                if index == c.TARGET_POSITION:
                    self._record({"t": self.now, "node": self.id, "kind": "target",
                                  "value": value})  # fmt: skip
        if controlword is not None:
            self._on_controlword(controlword, via="rpdo")

    def on_sync(self, t: float) -> None:
        self.now = t
        self._last_sync = t
        self._sync_count += 1
        if self.nmt_state != c.OPERATIONAL:
            return
        for cob, data in self._rpdo_buffer.items():
            self._apply_rpdo(self._rpdo_by_cob[cob], data)
        self._rpdo_buffer.clear()
        period = self.interpolation_period_s()
        self.axis.on_sync(period, float(self.value(c.MAX_PROFILE_VELOCITY)),
                          float(self.value(c.MAX_ACCELERATION)))  # fmt: skip
        self._last_motion = t
        self._supervise(t)
        self._send_tpdos()
        self._motion(period)

    def interpolation_period_s(self) -> float:
        value = int(self.value(c.INTERPOLATION_PERIOD, 1))
        return value * 10.0 ** int(self.value(c.INTERPOLATION_PERIOD, 2))

    def _pdo_data(self, pdo: _Pdo) -> bytes:
        values = [self.value(index, sub) for index, sub, _ in pdo.entries]
        return struct.pack("<" + "".join(code for _, _, code in pdo.entries), *values)

    def _send_tpdos(self) -> None:
        drop = self.tpdo_drop is None or self.tpdo_drop > 0
        if drop and self.tpdo_drop is not None:
            self.tpdo_drop -= 1
        for pdo in self.tpdos:
            if not pdo.valid or pdo.transmission > 240:
                continue
            if pdo.transmission and self._sync_count % pdo.transmission:
                continue
            data = self._pdo_data(pdo)
            if pdo.transmission == 0 and data == pdo.last:
                continue  # acyclic synchronous: only what changed
            pdo.last = data
            if drop:
                continue
            if self.tpdo_delay:
                self._late.append((self._sync_count + self.tpdo_delay, pdo.cob_id, data))
            else:
                self._emit(pdo.cob_id, data)
        while self._late and self._late[0][0] <= self._sync_count:
            _, cob, data = self._late.popleft()
            self._emit(cob, data)

    # ================================================================ CiA 402
    def statusword(self) -> int:
        word = STATE_BITS.get(self.state, 0) | SW_REMOTE
        if self.state not in (PowerState.START, PowerState.NOT_READY_TO_SWITCH_ON):
            word |= SW_VOLTAGE_ENABLED
        csp = int(self.value(c.MODES_OF_OPERATION)) == c.MODE_CSP
        if self.state is PowerState.OPERATION_ENABLED and csp:
            word |= SW_CSP_FOLLOWS
            if abs(self.target - self.axis.sample()[0]) <= self._window():
                word |= SW_TARGET_REACHED
        if self._limited:
            word |= SW_INTERNAL_LIMIT
        if self._fe_since is not None:
            word |= SW_CSP_FOLLOWING_ERROR
        return word

    def _window(self) -> float:
        window = int(self.value(c.FOLLOWING_ERROR_WINDOW))
        return math.inf if window == 0xFFFFFFFF else float(window)

    def _demand(self) -> float:
        return self.axis.sample()[0] if self.demand is None else self.demand

    def _run(self, event: Event) -> bool:
        found = transition(self.state, event)
        if found is None:
            return False
        number, target = found
        if number == 16 and not 5 <= int(self.value(c.QUICK_STOP_OPTION)) <= 8:
            return False
        torque_was_on = self.state in TORQUE_ON
        self.state = target
        self.transitions.append((self.now, number, target))
        if target is PowerState.QUICK_STOP_ACTIVE and int(self.value(c.QUICK_STOP_OPTION)) == 0:
            return self._run(Event.QUICK_STOP_FINISHED)  # option 0: drive function off at once
        if target is PowerState.FAULT_REACTION_ACTIVE and (
            not torque_was_on or int(self.value(c.FAULT_REACTION_OPTION)) == 0
        ):  # nothing moving, or option 0 (drive function off at once): the reaction is over
            return self._run(Event.FAULT_REACTION_FINISHED)
        if target is PowerState.OPERATION_ENABLED:  # from where the motor stands: no jump
            self.demand = self.axis.sample()[0]
            self.demand_velocity = 0.0
            self._fe_since = None
        torque_on = target in TORQUE_ON
        if torque_on != torque_was_on or target is PowerState.OPERATION_ENABLED:
            self.axis.command(self._demand(), 0.0, torque_on)
        return True

    def _on_controlword(self, controlword: int, via: str = "sdo") -> None:
        rising_reset = controlword & FAULT_RESET_BIT and not self.controlword & FAULT_RESET_BIT
        if controlword != self.controlword:
            self._record({"t": self.now, "node": self.id, "kind": "controlword",
                          "value": controlword, "via": via})  # fmt: skip
        self.controlword = controlword
        if rising_reset:
            if self.state is PowerState.FAULT:
                self.error_code = self.error_register = 0
                self._run(Event.FAULT_RESET)
                self._emcy(0)  # error reset
            return
        event = command_in(controlword)
        if event is not None and self._run(event) and event is Event.ENABLE_OPERATION:
            self._run(event)  # "switch on + enable operation": 3, then 4

    def fault(self, code: int, t: float) -> None:
        """The drive faults with EMCY ``code`` (13, then its fault reaction and 14)."""
        if self.state in (PowerState.FAULT, PowerState.FAULT_REACTION_ACTIVE):
            return
        self.now = t
        self.error_code = code
        self.error_register = c.error_register(code)
        self._emcy(code)
        self._run(Event.FAULT)

    def _emcy(self, code: int) -> None:
        """EMCY ``code`` (0: error reset); not in NMT STOPPED."""
        if self.nmt_state in (c.PRE_OPERATIONAL, c.OPERATIONAL):
            register = self.error_register | c.error_register(code) if code else 0
            self._emit(c.EMCY + self.id, struct.pack("<HB5x", code, register))

    def _supervise(self, t: float) -> None:
        position = self.axis.sample()[0]
        self.following_error = self._demand() - position
        enabled = self.state is PowerState.OPERATION_ENABLED
        if enabled and abs(self.following_error) > self._window():
            if self._fe_since is None:
                self._fe_since = t
            timeout = int(self.value(c.FOLLOWING_ERROR_TIMEOUT)) * 1e-3
            if t - self._fe_since >= timeout - 1e-9:
                self.fault(c.EMCY_FOLLOWING_ERROR, t)
        else:
            self._fe_since = None

    def _motion(self, period: float) -> None:
        """The demand for the coming period: the CSP target (within the software limits),
        or a stopping ramp at the quick stop deceleration, or hold."""
        state = self.state
        csp = int(self.value(c.MODES_OF_OPERATION)) == c.MODE_CSP
        if state is PowerState.OPERATION_ENABLED and csp:
            lo = int(self.value(c.SOFTWARE_LIMIT, 1))
            hi = int(self.value(c.SOFTWARE_LIMIT, 2))
            target = float(self.target)
            self._limited = lo < hi and not lo <= target <= hi
            if self._limited:
                target = min(max(target, lo), hi)
            self.demand_velocity = (target - self._demand()) / period
            self.demand = target
            self.axis.command(target, float(self.velocity_offset), True)
        elif state in (PowerState.QUICK_STOP_ACTIVE, PowerState.FAULT_REACTION_ACTIVE):
            step = float(self.value(c.QUICK_STOP_DECELERATION)) * period
            v = self.demand_velocity
            v = 0.0 if abs(v) <= step else v - math.copysign(step, v)
            self.demand_velocity = v
            self.demand = self._demand() + v * period
            self.axis.command(self.demand, v, True)
            if v == 0.0:
                if state is PowerState.FAULT_REACTION_ACTIVE:
                    self._run(Event.FAULT_REACTION_FINISHED)
                elif 1 <= int(self.value(c.QUICK_STOP_OPTION)) <= 4:
                    self._run(Event.QUICK_STOP_FINISHED)
        else:  # not enabled, or enabled in a mode this drive does not run: hold
            self.demand = self.axis.sample()[0]
            self.demand_velocity = 0.0
            self.axis.command(self.demand, 0.0, state is PowerState.OPERATION_ENABLED)

    # ================================================================ time
    def tick(self, t: float) -> None:
        """Duties on the drive's own clock at drive time ``t``: heartbeat, event-timer
        TPDOs, the SYNC-loss watchdog, a stopping ramp while no SYNC comes."""
        if t < self.now - 1e-9:  # a new time base (the host's again): restart the schedules
            self._next_heartbeat = t
            self._last_sync = None if self._last_sync is None else t
            self._last_motion = t
            for pdo in self.tpdos:
                pdo.due_t = t
        self.now = t
        if (
            self._sync_watchdog
            and self.state is PowerState.OPERATION_ENABLED
            and self._last_sync is not None
            and t - self._last_sync > int(self.value(c.SYNC_LOSS_TIMEOUT)) * 1e-3 > 0
        ):
            self.fault(c.EMCY_HEARTBEAT_OR_SYNC_LOSS, t)
        if self.state in (PowerState.QUICK_STOP_ACTIVE, PowerState.FAULT_REACTION_ACTIVE):
            period = self.interpolation_period_s()
            if t - self._last_motion > 2 * period:  # no SYNC: the ramp runs on its own clock
                while self._last_motion + period <= t and self.state in (
                    PowerState.QUICK_STOP_ACTIVE,
                    PowerState.FAULT_REACTION_ACTIVE,
                ):
                    self._last_motion += period
                    self.axis.on_sync(period, float(self.value(c.MAX_PROFILE_VELOCITY)),
                                      float(self.value(c.MAX_ACCELERATION)))  # fmt: skip
                    self._motion(period)
        if self.nmt_state == c.OPERATIONAL and self._timed_tpdos:
            for pdo in self._timed_tpdos:
                if t >= pdo.due_t:
                    pdo.due_t = t + pdo.event_ms * 1e-3
                    self._emit(pdo.cob_id, self._pdo_data(pdo))
        heartbeat = int(self.value(c.HEARTBEAT_TIME)) * 1e-3
        if heartbeat > 0 and t >= self._next_heartbeat - 1e-12:
            if not self.no_heartbeat:
                self._emit(c.HEARTBEAT + self.id, bytes([self.nmt_state]))
            while self._next_heartbeat <= t + 1e-12:
                self._next_heartbeat += heartbeat
