"""CANopen master for CiA 402 drives in cyclic synchronous position mode (CSP).

Built on ``canopen`` over any python-can bus: ``Network`` and ``RemoteNode``, the NMT master
(commands; boot-up and heartbeat consumed by its ``on_heartbeat``, reported through
heartbeat callbacks), the EMCY consumer (``EmcyConsumer`` callbacks), the SDO client with
the object dictionary's typed values (``node.sdo[index][sub].raw``), PDO maps, the CiA 402
tables of ``canopen.profiles.p402.State402`` (:mod:`.statemachine`) and the abort / EMCY
texts (:mod:`.objects`). Two phases:

* blocking (``configure``, ``prepare``, ``shut_down``): a ``can.Notifier`` thread feeds the
  network, SDO transfers wait for their answers (with timeouts). Every refusal is one line
  naming the joint, the node and what the code means.
* cyclic (``write`` / ``sync`` / ``pump``): no thread, nothing waits. ``pump`` drains the
  receive queue (``bus.recv(0)``), decodes the TPDOs itself and hands every other frame
  (heartbeat, EMCY) to canopen's consumers; ``write`` sends one RPDO (two with velocity
  feed-forward) per node; ``sync`` sends the SYNC.

Joint <-> drive units: counts = zero_counts + sign * q * counts_per_rev * gear_ratio / 2 pi.
"""

from __future__ import annotations

import math
import struct
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import can
import canopen
import numpy as np
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from . import objects as o
from .busload import cyclic_load
from .statemachine import (
    CW_DISABLE_VOLTAGE,
    CW_FAULT_RESET,
    CW_QUICK_STOP,
    CW_SHUTDOWN,
    CW_SWITCH_ON,
    POWERED,
    State,
    next_controlword,
    state_of,
)
from .trace import BusTrace

#: the master-side dictionary of a CiA 402 CSP drive: the objects this driver uses
EDS_PATH = Path(__file__).with_name("cia402_drive.eds")
#: vendor 0x00535053 (spray-stack's paint drive): its manufacturer object 0x2000, the
#: SYNC-loss timeout, is written to its drives only
SYNC_LOSS_VENDOR_ID = 0x00535053
_INT32 = (-(2**31), 2**31 - 1)


class Refused(Exception):
    """A one-line reason why the bus or a drive cannot be used (nothing has moved)."""


@dataclass(frozen=True)
class JointDrive:
    """One joint on one drive: scaling and the robot's limits (rad, rad/s, rad/s²)."""

    name: str
    node_id: int
    counts_per_rev: int
    gear_ratio: float
    sign: int
    zero_counts: int
    lower: float
    upper: float
    velocity: float
    acceleration: float
    vendor_id: int | None = None
    product_code: int | None = None

    @property
    def counts_per_rad(self) -> float:
        return self.counts_per_rev * self.gear_ratio / (2 * math.pi)

    @property
    def label(self) -> str:
        return f"{self.name} (node {self.node_id})"

    def to_counts(self, q: float) -> int:
        return int(round(self.zero_counts + self.sign * q * self.counts_per_rad))

    def to_rad(self, counts: float) -> float:
        return (counts - self.zero_counts) * self.sign / self.counts_per_rad

    def velocity_counts(self, v: float) -> int:
        return int(round(self.sign * v * self.counts_per_rad))


@dataclass(frozen=True)
class MasterSettings:
    period_s: float
    bitrate: int
    velocity_feedforward: bool = True
    heartbeat_ms: int = 100
    boot_timeout_s: float = 2.0
    sdo_timeout_s: float = 0.5
    following_error_window_rad: float = math.radians(2.0)
    following_error_timeout_ms: int = 20
    bus_load_max: float = 0.7
    tpdo_max_age_cycles: int = 2
    velocity_margin: float = 1.2  # 0x607F = margin x the robot's velocity limit
    sync_loss_timeout_ms: int = 100  # drive watchdog 0x2000 (our drive only)
    eds: Path = EDS_PATH


@dataclass
class _Axis:
    """What the master knows of one drive in the cyclic phase."""

    statusword: int = 0
    state: State | None = None
    position: float = 0.0  # counts
    velocity: float = 0.0  # counts/s
    answered_sync: int = 0  # SYNC count the last TPDO answered
    answered_t: float = 0.0
    previous_position: float | None = None
    heartbeat_t: float | None = None
    fault: str | None = None
    controlword: int = CW_SWITCH_ON
    target: int = 0
    target_at_sync: list[int] = field(default_factory=lambda: [0, 0])  # [k-1, k]
    fe_max: float = 0.0
    fe_sumsq: float = 0.0
    fe_n: int = 0
    age_max_s: float = 0.0
    age_sum_s: float = 0.0
    age_n: int = 0


class _TracedNetwork(canopen.Network):
    """canopen's Network whose sends are traced and may fail without raising through."""

    def __init__(self, bus, trace: BusTrace | None):
        super().__init__(bus)
        self.trace = trace

    sync_at: float | None = None  # run time of the SYNC being sent (for the trace)

    def send_message(self, can_id: int, data, remote: bool = False) -> None:
        msg = can.Message(
            arbitration_id=can_id, data=bytes(data), is_extended_id=False, is_remote_frame=remote
        )
        with self.send_lock:
            self.bus.send(msg)
        if self.trace is not None:
            at = self.sync_at if can_id == o.SYNC_COB else None
            self.trace.add(can_id, bytes(msg.data), rx=False, at=at)


class _Receiver(can.Listener):
    def __init__(self, master: Cia402Master):
        self._m = master

    def on_message_received(self, msg: can.Message) -> None:
        self._m._receive(msg)


class Cia402Master:
    def __init__(
        self,
        bus: can.BusABC,
        joints: list[JointDrive],
        settings: MasterSettings,
        trace: BusTrace | None = None,
    ):
        self.bus = bus
        self.joints = list(joints)
        self.s = settings
        self.trace = trace
        self.network = _TracedNetwork(bus, trace)
        self.nodes: list[canopen.RemoteNode] = []
        self.axes = [_Axis() for _ in self.joints]
        self._notifier: can.Notifier | None = None
        self._booted: set[int] = set()
        self._sync_count = 0
        self._sync_t: list[float] = [0.0]
        self._sync_log: deque[tuple[int, float, float]] = deque(maxlen=64)
        self.real_time = False  # set by the owner: TPDO due-ness on the wall clock
        self.age_samples: list[float] = []  # oldest TPDO at each supervision (s)
        self._now = 0.0
        self.goal = State.SWITCHED_ON
        self.bus_load = 0.0
        self.write_error: str | None = None  # the bus refused a frame, or is gone
        self.written = False  # RPDOs sent since the last SYNC
        self._by_node = {j.node_id: i for i, j in enumerate(self.joints)}
        #: COB-IDs only this master sends on (NMT, SYNC, RPDOs, SDO requests)
        self._tx_ids = {o.NMT_COB, o.SYNC_COB} | {
            base + j.node_id
            for j in self.joints
            for base in (o.RPDO1_BASE, o.RPDO1_BASE + 0x100, o.SDO_RX_BASE)
        }
        # The cyclic frames are packed and unpacked here with fixed structs, not through
        # canopen's PdoMap (a per-variable walk and a Message per frame): the loop sends 6-12
        # RPDOs and decodes 6-12 TPDOs every 4 ms on a shared host. The layouts are the
        # ones configure() mapped and read back.
        self._fmt1 = struct.Struct("<Hi")  # controlword + target / statusword + position
        self._fmt2 = struct.Struct("<i")  # velocity offset / velocity actual
        self.shut_down_sent = False

    # ================================================================ blocking phase
    def start_notifier(self) -> None:
        if self._notifier is None:
            self._notifier = can.Notifier(self.bus, [_Receiver(self)], 0.05)

    def stop_notifier(self) -> None:
        if self._notifier is not None:
            self._notifier.stop(1.0)
            self._notifier = None

    def compute_bus_load(self):
        """Worst-case load of the cyclic traffic (SYNC + every node's RPDOs and TPDOs)."""
        ff = self.s.velocity_feedforward
        sizes = [[6, 6] + ([4, 4] if ff else []) for _ in self.joints]
        load = cyclic_load(sizes, self.s.period_s, self.s.bitrate)
        self.bus_load = load.fraction
        return load

    def check_bus_load(self) -> None:
        ff = self.s.velocity_feedforward
        load = self.compute_bus_load()
        if load.fraction > self.s.bus_load_max:
            raise Refused(
                f"CAN bus load {load.fraction:.0%} (worst case {load.bits_per_cycle} bits per "
                f"{self.s.period_s * 1e3:g} ms cycle at {self.s.bitrate / 1e3:g} kbit/s for "
                f"{len(self.joints)} drives) exceeds bus_load_max {self.s.bus_load_max:.0%}: "
                f"use a longer control period, "
                f"{'no velocity feed-forward, ' if ff else ''}a higher bitrate or a second bus"
            )

    def configure(self) -> None:
        """Everything up to SWITCH ON DISABLED in NMT PRE-OPERATIONAL: boot, identity, SDO
        parameters, PDO mapping read back. Raises :class:`Refused` on the first problem."""
        self.check_bus_load()
        for j in self.joints:
            lo, hi = sorted((j.to_counts(j.lower), j.to_counts(j.upper)))
            if lo < _INT32[0] or hi > _INT32[1]:
                raise Refused(f"{j.label}: position limits do not fit 32-bit counts")
        self.start_notifier()
        for i, j in enumerate(self.joints):
            node = canopen.RemoteNode(j.node_id, str(self.s.eds))
            node.sdo.RESPONSE_TIMEOUT = self.s.sdo_timeout_s
            self.network.add_node(node)  # subscribes canopen's NMT, EMCY and SDO consumers
            node.nmt.add_heartbeat_callback(lambda state, i=i: self._on_heartbeat(i, state))
            node.emcy.add_callback(lambda error, i=i: self._on_emcy(i, error))
            self.nodes.append(node)
        self._boot_all()
        for j, node in zip(self.joints, self.nodes, strict=True):
            self._configure_node(j, node)

    def _boot_all(self) -> None:
        """NMT reset communication, every boot-up seen within ``boot_timeout_s``. The
        boot-ups are caught by the heartbeat callbacks (canopen's ``wait_for_bootup``
        waits for one node at a time and misses a boot-up that came before the wait)."""
        self._booted.clear()
        for node in self.nodes:
            node.nmt.state = "RESET COMMUNICATION"
        deadline = time.monotonic() + self.s.boot_timeout_s
        while time.monotonic() < deadline and len(self._booted) < len(self.joints):
            time.sleep(0.005)
        for j in self.joints:
            if j.node_id not in self._booted:
                raise Refused(
                    f"{j.label}: no boot-up within {self.s.boot_timeout_s:g} s after NMT reset "
                    "communication (drive missing or unpowered, wrong node id or bitrate?)"
                )
        for node in self.nodes:
            node.nmt.state = "PRE-OPERATIONAL"

    @staticmethod
    def _variable(j: JointDrive, node, index: int, sub: int):
        var = node.sdo.get_variable(index, sub)
        if var is None:
            raise Refused(
                f"{j.label}: 0x{index:04X}:{sub:02X} is not in the master's object dictionary "
                "(hardware.arm.eds)"
            )
        return var

    def _sdo_read(self, j: JointDrive, node, index: int, sub: int = 0):
        """A typed value read by SDO (the dictionary gives its type)."""
        try:
            return self._variable(j, node, index, sub).raw
        except SdoAbortedError as exc:
            raise Refused(
                f"{j.label}: SDO read 0x{index:04X}:{sub:02X} refused: abort 0x{exc.code:08X} "
                f"{o.sdo_abort_text(exc.code)}"
            ) from None
        except (SdoCommunicationError, ValueError, struct.error) as exc:
            raise Refused(f"{j.label}: SDO read 0x{index:04X}:{sub:02X} failed: {exc}") from None

    def read_object(self, joint: str, index: int | str, subindex: int | str | None = None):
        """One object of ``joint``'s drive by SDO, typed by the object dictionary (int,
        float or str); ``index`` / ``subindex`` by number or by the EDS's name, no subindex
        for a plain variable. Blocking phase only (after :meth:`configure`); raises
        :class:`Refused` naming the joint, the object and what went wrong."""
        k = next(i for i, j in enumerate(self.joints) if j.name == joint)
        j, node = self.joints[k], self.nodes[k]
        where = f"0x{index:04X}" if isinstance(index, int) else repr(index)
        if subindex is not None:
            where += f":{subindex:02X}" if isinstance(subindex, int) else f" {subindex!r}"
        try:
            var = node.sdo[index] if subindex is None else node.sdo[index][subindex]
            return var.raw
        except KeyError:
            raise Refused(f"{j.label}: {where} is not in the drive's object dictionary") from None
        except SdoAbortedError as exc:
            raise Refused(
                f"{j.label}: SDO read {where} refused: abort 0x{exc.code:08X} "
                f"{o.sdo_abort_text(exc.code)}"
            ) from None
        except (SdoCommunicationError, ValueError, struct.error) as exc:
            raise Refused(f"{j.label}: SDO read {where} failed: {exc}") from None

    def _sdo_write(self, j: JointDrive, node, index: int, sub: int, value, optional=False) -> bool:
        """A typed value written by SDO; ``optional``: a drive without the object is fine."""
        try:
            self._variable(j, node, index, sub).raw = value
            return True
        except SdoAbortedError as exc:
            if optional and exc.code in (0x06020000, 0x06090011):
                return False
            raise Refused(
                f"{j.label}: SDO write 0x{index:04X}:{sub:02X} = {value} refused: abort "
                f"0x{exc.code:08X} {o.sdo_abort_text(exc.code)}"
            ) from None
        except (SdoCommunicationError, ValueError, struct.error) as exc:
            raise Refused(
                f"{j.label}: SDO write 0x{index:04X}:{sub:02X} = {value} failed: {exc}"
            ) from None

    def _configure_node(self, j: JointDrive, node) -> None:
        s = self.s
        device_type = self._sdo_read(j, node, o.DEVICE_TYPE)
        if device_type & 0xFFFF != 402:
            raise Refused(
                f"{j.label}: device type 0x{device_type:08X} is profile {device_type & 0xFFFF}, "
                "not a CiA 402 drive"
            )
        vendor = self._sdo_read(j, node, o.IDENTITY, 1)
        product = self._sdo_read(j, node, o.IDENTITY, 2)
        if (j.vendor_id is not None and vendor != j.vendor_id) or (
            j.product_code is not None and product != j.product_code
        ):
            raise Refused(
                f"{j.label}: identity 0x1018 is vendor 0x{vendor:08X} product 0x{product:08X}, "
                f"the cell config expects vendor 0x{j.vendor_id or vendor:08X} "
                f"product 0x{j.product_code or product:08X}"
            )
        w = self._sdo_write
        w(j, node, o.MODES_OF_OPERATION, 0, o.MODE_CSP)
        deadline = time.monotonic() + s.sdo_timeout_s
        while self._sdo_read(j, node, o.MODES_OF_OPERATION_DISPLAY) != o.MODE_CSP:
            if time.monotonic() > deadline:
                raise Refused(f"{j.label}: 0x6061 does not show CSP (8) after 0x6060 = 8")
            time.sleep(0.01)
        value, index = _interpolation_period(s.period_s)
        w(j, node, o.INTERPOLATION_TIME_PERIOD, 1, value)
        w(j, node, o.INTERPOLATION_TIME_PERIOD, 2, index)
        lo, hi = sorted((j.to_counts(j.lower), j.to_counts(j.upper)))
        w(j, node, o.SOFTWARE_POSITION_LIMIT, 1, lo)
        w(j, node, o.SOFTWARE_POSITION_LIMIT, 2, hi)
        window = int(round(s.following_error_window_rad * j.counts_per_rad))
        w(j, node, o.FOLLOWING_ERROR_WINDOW, 0, min(window, 0xFFFFFFFE))
        w(j, node, o.FOLLOWING_ERROR_TIMEOUT, 0, s.following_error_timeout_ms)
        vmax = int(round(s.velocity_margin * j.velocity * j.counts_per_rad))
        amax = int(round(s.velocity_margin * j.acceleration * j.counts_per_rad))
        w(j, node, o.MAX_PROFILE_VELOCITY, 0, min(vmax, 0xFFFFFFFF))
        w(j, node, o.MAX_ACCELERATION, 0, min(amax, 0xFFFFFFFF), optional=True)
        w(j, node, o.QUICK_STOP_DECELERATION, 0, min(amax, 0xFFFFFFFF), optional=True)
        w(j, node, o.QUICK_STOP_OPTION, 0, 2, optional=True)
        if vendor == SYNC_LOSS_VENDOR_ID:
            w(j, node, 0x2000, 0, s.sync_loss_timeout_ms, optional=True)
        w(j, node, o.HEARTBEAT_PRODUCER, 0, s.heartbeat_ms)
        ff = s.velocity_feedforward
        self._map(j, node, node.rpdo, 1, [(o.CONTROLWORD, 16), (o.TARGET_POSITION, 32)], True)
        self._map(j, node, node.rpdo, 2, [(o.VELOCITY_OFFSET, 32)], ff)
        self._map(j, node, node.tpdo, 1, [(o.STATUSWORD, 16), (o.POSITION_ACTUAL, 32)], True)
        self._map(j, node, node.tpdo, 2, [(o.VELOCITY_ACTUAL, 32)], ff)

    def _map(self, j: JointDrive, node, pdos, number: int, entries, enabled: bool) -> None:
        """Map one PDO (transmission type 1: every SYNC), read it back, refuse a mismatch."""
        kind = "RPDO" if pdos is node.rpdo else "TPDO"
        base = o.RPDO1_BASE if kind == "RPDO" else o.TPDO1_BASE
        cob_id = base + 0x100 * (number - 1) + j.node_id
        try:
            pdo = pdos[number]
            pdo.read()
            if not enabled and not pdo.enabled:
                return
            pdo.clear()
            if enabled:
                for index, _bits in entries:
                    pdo.add_variable(index, 0)
            pdo.cob_id = cob_id
            pdo.trans_type = 1
            pdo.enabled = enabled
            pdo.save()
            pdo.read()
        except SdoAbortedError as exc:
            if not enabled and exc.code in (0x06020000, 0x06090011):
                return  # the drive has no such PDO: nothing to switch off
            raise Refused(
                f"{j.label}: {kind}{number} mapping refused: abort 0x{exc.code:08X} "
                f"{o.sdo_abort_text(exc.code)}"
            ) from None
        except (SdoCommunicationError, KeyError) as exc:
            raise Refused(f"{j.label}: {kind}{number} mapping failed: {exc}") from None
        finally:  # decoded here (the cyclic path), not by canopen's PdoMap
            if cob_id in self.network.subscribers:
                self.network.unsubscribe(cob_id)
        got = [(v.index, v.length) for v in pdo.map] if pdo.enabled else []
        want = list(entries) if enabled else []
        problems = []
        if got != want:
            problems.append(f"maps {_entries(got)}, expected {_entries(want)}")
        if enabled and (pdo.cob_id != cob_id or pdo.trans_type != 1):
            problems.append(
                f"COB-ID 0x{pdo.cob_id or 0:03X} / transmission type {pdo.trans_type}, expected "
                f"0x{cob_id:03X} / 1"
            )
        if problems:
            raise Refused(f"{j.label}: {kind}{number} read back {'; '.join(problems)}")

    def prepare(self) -> None:
        """Each drive NMT OPERATIONAL and its 402 state machine to SWITCHED ON (a fault reset
        first if it is in FAULT), target = actual position: all by SDO."""
        for node in self.nodes:
            node.nmt.state = "OPERATIONAL"
        self.shut_down_sent = False
        for i, (j, node) in enumerate(zip(self.joints, self.nodes, strict=True)):
            state = self._state_by_sdo(j, node)
            if state is State.FAULT:
                self._sdo_write(j, node, o.CONTROLWORD, 0, CW_DISABLE_VOLTAGE)
                self._sdo_write(j, node, o.CONTROLWORD, 0, CW_FAULT_RESET)
                state = self._wait_state(j, node, {State.SWITCH_ON_DISABLED}, "fault reset")
            actual = self._sdo_read(j, node, o.POSITION_ACTUAL)
            self._sdo_write(j, node, o.TARGET_POSITION, 0, actual)
            for cw, want in ((CW_SHUTDOWN, State.READY_TO_SWITCH_ON), (CW_SWITCH_ON, None)):
                self._sdo_write(j, node, o.CONTROLWORD, 0, cw)
                if want is not None:
                    self._wait_state(j, node, {want}, "shutdown")
            self._wait_state(j, node, {State.SWITCHED_ON}, "switch on")
            ax = self.axes[i]
            ax.position = ax.target = actual
            ax.target_at_sync = [actual, actual]
            ax.statusword = self._sdo_read(j, node, o.STATUSWORD)
            ax.state = state_of(ax.statusword)
            ax.controlword = CW_SWITCH_ON
            ax.fault = None
        self.goal = State.SWITCHED_ON

    def shut_down(self, nmt_state: str = "PRE-OPERATIONAL") -> list[str]:
        """Outside the loop, the end of every program: each drive to SWITCH ON DISABLED by
        SDO — a drive still holding torque by quick stop (11, then 12 when its ramp ends),
        a drive switched on but not moving by disable voltage (7, 10) — then every node to
        NMT ``nmt_state`` (PRE-OPERATIONAL or STOPPED). Blocking, bounded by the SDO timeout
        per drive; a drive in FAULT stays there (a fault reset is the operator's). Returns
        the problems, one line each."""
        errors = []
        for j, node in zip(self.joints, self.nodes, strict=True):
            try:
                state = self._state_by_sdo(j, node)
                if state in POWERED:
                    self._sdo_write(j, node, o.CONTROLWORD, 0, CW_QUICK_STOP)
                    self._wait_state(j, node, {State.SWITCH_ON_DISABLED}, "quick stop")
                elif state in (State.SWITCHED_ON, State.READY_TO_SWITCH_ON):
                    self._sdo_write(j, node, o.CONTROLWORD, 0, CW_DISABLE_VOLTAGE)
                    self._wait_state(j, node, {State.SWITCH_ON_DISABLED}, "disable voltage")
            except Refused as exc:
                errors.append(str(exc))
        for j, node in zip(self.joints, self.nodes, strict=True):
            try:
                node.nmt.state = nmt_state
            except (can.CanError, OSError) as exc:
                errors.append(f"{j.label}: NMT {nmt_state.lower()} not sent: {exc}")
        self.shut_down_sent = True
        return errors

    def _state_by_sdo(self, j, node) -> State | None:
        return state_of(self._sdo_read(j, node, o.STATUSWORD))

    def _wait_state(self, j, node, states: set[State], what: str) -> State:
        deadline = time.monotonic() + self.s.sdo_timeout_s
        while True:
            state = self._state_by_sdo(j, node)
            if state in states:
                return state
            if time.monotonic() > deadline:
                names = " / ".join(s.value for s in states)
                shown = state.value if state else "an undefined state"
                raise Refused(f"{j.label}: after {what} the drive shows {shown}, not {names}")
            time.sleep(0.005)

    # ================================================================ receive
    def _receive(self, msg: can.Message) -> None:
        if msg.arbitration_id in self._tx_ids and not msg.is_error_frame:
            return  # our own frame echoed (udp_multicast, receive_own_messages): traced as sent
        if self.trace is not None:
            self.trace.add(msg.arbitration_id, bytes(msg.data), rx=True, wall=msg.timestamp)
        if msg.is_error_frame:
            return
        can_id = msg.arbitration_id
        i = self._by_node.get(can_id & 0x7F)
        fn = can_id & 0x780
        if i is not None and self._notifier is None and fn in (0x180, 0x280):
            self._on_tpdo(i, fn, bytes(msg.data))
            return
        self.network.notify(can_id, msg.data, msg.timestamp)

    def _on_tpdo(self, i: int, fn: int, data: bytes) -> None:
        ax = self.axes[i]
        j = self.joints[i]
        if fn == 0x180:
            if len(data) < 6:
                self._fault(i, f"{j.label}: TPDO1 of {len(data)} bytes, expected 6")
                return
            ax.statusword, position = self._fmt1.unpack_from(data)
            ax.state = state_of(ax.statusword)
            if ax.previous_position is not None and not self.s.velocity_feedforward:
                ax.velocity = (position - ax.previous_position) / self.s.period_s
            ax.previous_position = ax.position = position
            ax.answered_sync = self._sync_count
            ax.answered_t = self._sync_t[-1]
            if self._sync_count >= 2 and ax.state is State.OPERATION_ENABLED:
                error = abs(ax.target_at_sync[0] - position) / j.counts_per_rad
                ax.fe_max = max(ax.fe_max, error)
                ax.fe_sumsq += error * error
                ax.fe_n += 1
            if ax.state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
                self._fault(
                    i, f"{j.label}: drive in {ax.state.value} (statusword 0x{ax.statusword:04X})"
                )
        elif len(data) >= 4:
            (ax.velocity,) = self._fmt2.unpack_from(data)

    def _on_heartbeat(self, i: int, state: int) -> None:
        """canopen's NMT master heard node ``i``'s heartbeat (or boot-up, state 0)."""
        j = self.joints[i]
        if state == 0:
            self._booted.add(j.node_id)
        if self._notifier is not None:
            return  # the blocking phase: boot-ups only
        self.axes[i].heartbeat_t = self._now
        if state == 0:
            self.axes[i].state = State.SWITCH_ON_DISABLED  # a drive that just booted: no torque
            self._fault(i, f"{j.label}: drive rebooted (boot-up message mid-run)")
        elif state != 5:
            name = o.NMT_STATE_NAMES.get(state, str(state))
            self._fault(i, f"{j.label}: drive left NMT OPERATIONAL (heartbeat says {name})")

    def _on_emcy(self, i: int, error) -> None:
        """canopen's EMCY consumer got node ``i``'s emergency (an error reset is none)."""
        if error.code & 0xFF00 == 0:
            return
        self._fault(
            i,
            f"{self.joints[i].label}: EMCY 0x{error.code:04X} {o.emcy_text(error.code)} "
            f"(error register 0x{error.register:02X})",
        )

    def _fault(self, i: int, text: str) -> None:
        if self.axes[i].fault is None:
            self.axes[i].fault = text

    # ================================================================ cyclic phase
    def start_cyclic(self, t: float) -> None:
        self.stop_notifier()
        self._now = t
        for ax in self.axes:
            ax.heartbeat_t = t
        self._sync_t = [t]
        self._sync_log.clear()
        self._sync_count = 0
        for ax in self.axes:
            ax.answered_sync, ax.answered_t = 0, t

    def pump(self, t: float) -> None:
        """Decode every frame waiting in the receive queue (never waits)."""
        self._now = t
        if self.trace is not None:
            self.trace.cycle(t)
        while True:
            try:
                msg = self.bus.recv(0.0)
            except Exception as exc:  # the bus is gone (remote: the server closed the link)
                text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                self.write_error = self.write_error or f"CAN bus receive failed: {text}"
                return
            if msg is None:
                return
            self._receive(msg)

    def _due_syncs(self, t: float) -> int:
        """SYNCs sent at least a period ago: their TPDOs should be here. On the wall clock
        in real time, so a host that stalled and then cycles back to back does not count
        its own burst of SYNCs as missing answers."""
        period = self.s.period_s
        wall = time.monotonic()
        for count, t_sync, wall_sync in reversed(self._sync_log):
            if (wall - wall_sync if self.real_time else t - t_sync) >= period - 1e-9:
                return count
        return 0

    def supervise(self, t: float) -> None:
        limit = 1.5 * self.s.heartbeat_ms * 1e-3
        due = self._due_syncs(t)
        self.age_samples.append(max(t - a.answered_t for a in self.axes))
        for i, (j, ax) in enumerate(zip(self.joints, self.axes, strict=True)):
            if ax.heartbeat_t is not None and t - ax.heartbeat_t > limit + 1e-9:
                self._fault(
                    i,
                    f"{j.label}: no heartbeat for {t - ax.heartbeat_t:.3f} s "
                    f"(> 1.5 x {self.s.heartbeat_ms} ms)",
                )
            missing = due - ax.answered_sync
            if missing >= self.s.tpdo_max_age_cycles:
                self._fault(
                    i,
                    f"{j.label}: no TPDO for {missing} SYNCs "
                    f"(TPDO {t - ax.answered_t:.3f} s old > {self.s.tpdo_max_age_cycles} cycles)",
                )
            age = t - ax.answered_t
            ax.age_max_s = max(ax.age_max_s, age)
            ax.age_sum_s += age
            ax.age_n += 1

    def request(self, goal: State) -> None:
        self.goal = goal

    def write(self, t: float, q: np.ndarray | None, v: np.ndarray | None) -> str | None:
        """Send this cycle's RPDOs (``q`` None: hold the targets); the error text if the bus
        refused a frame."""
        self._now = t
        ff = self.s.velocity_feedforward
        send = self.network.send_message
        try:
            for i, (j, ax) in enumerate(zip(self.joints, self.axes, strict=True)):
                goal = self.goal
                if ax.fault is not None and ax.state is State.FAULT:
                    goal = State.SWITCHED_ON  # a latched fault is reset by reset(), not here
                ax.controlword = next_controlword(ax.state, goal, ax.controlword)
                following = ax.state is State.OPERATION_ENABLED and goal is State.OPERATION_ENABLED
                if following and q is None:
                    velocity = 0  # hold the last target
                elif following:
                    ax.target = j.to_counts(float(q[i]))
                    velocity = j.velocity_counts(float(v[i])) if v is not None else 0
                else:  # not following yet: the target is where the drive stands
                    ax.target = int(round(ax.position))
                    velocity = 0
                send(j.node_id + o.RPDO1_BASE, self._fmt1.pack(ax.controlword, ax.target))
                if ff:
                    send(j.node_id + o.RPDO1_BASE + 0x100, self._fmt2.pack(velocity))
        except (can.CanError, OSError) as exc:
            self.write_error = self.write_error or f"CAN bus write failed: {exc}"
            return self.write_error
        self.written = True
        return None

    def sync(self, t: float) -> str | None:
        self._now = t
        for ax in self.axes:
            ax.target_at_sync = [ax.target_at_sync[1], ax.target]
        try:
            self.network.sync_at = t
            self.network.send_message(o.SYNC_COB, b"")
        except (can.CanError, OSError) as exc:
            self.write_error = self.write_error or f"CAN bus write (SYNC) failed: {exc}"
            return self.write_error
        self._sync_count += 1
        self._sync_t.append(t)
        self._sync_log.append((self._sync_count, t, time.monotonic()))
        self.written = False
        if len(self._sync_t) > 64:
            del self._sync_t[:-8]
        return None

    # ================================================================ state
    def positions(self) -> np.ndarray:
        return np.array([j.to_rad(a.position) for j, a in zip(self.joints, self.axes, strict=True)])

    def velocities(self) -> np.ndarray:
        return np.array(
            [
                a.velocity * j.sign / j.counts_per_rad
                for j, a in zip(self.joints, self.axes, strict=True)
            ]
        )

    def enabled(self) -> bool:
        if self.goal is State.OPERATION_ENABLED:
            return all(a.state is State.OPERATION_ENABLED for a in self.axes)
        return any(a.state in POWERED for a in self.axes)

    def fault(self) -> str | None:
        texts = [a.fault for a in self.axes if a.fault]
        if self.write_error:
            texts.insert(0, self.write_error)
        return "; ".join(texts) if texts else None

    def age_s(self, t: float) -> float:
        return max(t - a.answered_t for a in self.axes)

    def clear_faults(self) -> None:
        self.write_error = None
        for a in self.axes:
            a.fault = None

    def report(self) -> dict:
        out = {}
        for j, a in zip(self.joints, self.axes, strict=True):
            out[j.name] = {
                "node_id": j.node_id,
                "following_error_max_rad": a.fe_max,
                "following_error_rms_rad": math.sqrt(a.fe_sumsq / a.fe_n) if a.fe_n else 0.0,
                "tpdo_age_max_s": a.age_max_s,
                "tpdo_age_mean_s": a.age_sum_s / a.age_n if a.age_n else 0.0,
                "final_state": a.state.value if a.state else None,
            }
        return out

    def close(self) -> None:
        from drivers.canbus.loopback import shutdown_bus

        self.stop_notifier()
        shutdown_bus(self.bus)


def _interpolation_period(period_s: float) -> tuple[int, int]:
    """0x60C2 (value, index) with value * 10^index = the period exactly."""
    for index in range(-3, -7, -1):
        value = period_s / 10.0**index
        if abs(value - round(value)) < 1e-6 and 1 <= round(value) <= 255:
            return int(round(value)), index
    raise Refused(f"control period {period_s} s cannot be written to 0x60C2 (value x 10^index)")


def _entries(entries) -> str:
    return ", ".join(f"0x{index:04X}/{bits}" for index, bits in entries) or "nothing"
