"""The simulated CiA 402 drive on its own, against CiA 301 / 402 as the standards write them
(not against the master): raw CAN frames on python-can's in-process virtual bus, the drive's
clock stepped by the test. NMT and boot-up, heartbeat, the SDO server and its abort codes, the
DS301 PDO mapping rules, SYNC-driven CSP, the 402 state machine by transition number, EMCY,
the staged faults and what the drive records it was sent."""

from __future__ import annotations

import itertools
import struct

import can
import pytest

from drivers.sim_cia402 import Simulator
from drivers.sim_cia402.axes import JointScale
from drivers.sim_cia402.cia402 import (
    COMMANDS,
    STATE_BITS,
    TRANSITIONS,
    Event,
    PowerState,
    command_in,
)
from drivers.sim_cia402.device import SimulatedDrives
from drivers.sim_cia402.options import SimCia402Options
from stack.hal.faults import FaultKind, FaultSpec
from stack.hal.simulated import SimulatedDevice, registered_simulators, simulator_for

P = 0.004
_channels = itertools.count()
S = PowerState


class Wire:
    """The test's end of the bus: a python-can virtual bus beside the drives."""

    def __init__(self, nodes=(1,), **settings):
        self.channel = f"sim402-{next(_channels)}"
        scales = [JointScale(f"joint_{n}", n, 2**17, 50.0) for n in nodes]
        opts = SimCia402Options(motion="follower", **settings)
        self.dev = SimulatedDrives(
            {"interface": "virtual", "channel": self.channel}, scales, opts, clock="external"
        )
        self.bus = can.Bus(interface="virtual", channel=self.channel)
        self.t = 0.0

    def start(self) -> list[can.Message]:
        self.dev.start()
        return self.frames()

    def send(self, can_id: int, data: bytes = b"") -> list[can.Message]:
        self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        return self.frames()  # answered in this thread, before send returned

    def frames(self) -> list[can.Message]:
        out = []
        while (msg := self.bus.recv(0)) is not None:
            out.append(msg)
        return out

    def step(self, dt: float = P) -> list[can.Message]:
        self.t += dt
        self.dev.step(self.t)
        return self.frames()

    def nmt(self, command: int, node: int = 0) -> list[can.Message]:
        return self.send(0x000, bytes([command, node]))

    def sync(self) -> list[can.Message]:
        out = self.send(0x080)
        return out + self.step()

    # ---- SDO (CiA 301 7.2.4.3), written out as the frames are
    def download(self, node: int, index: int, sub: int, data: bytes) -> bytes:
        n = 4 - len(data)
        head = 0x20 | n << 2 | 0x03  # initiate download, expedited, size indicated
        (answer,) = self.send(
            0x600 + node, struct.pack("<BHB", head, index, sub) + data.ljust(4, b"\0")
        )
        assert answer.arbitration_id == 0x580 + node
        return bytes(answer.data)

    def upload(self, node: int, index: int, sub: int = 0) -> bytes:
        (answer,) = self.send(0x600 + node, struct.pack("<BHB4x", 0x40, index, sub))
        return bytes(answer.data)

    def write(self, node: int, index: int, sub: int, fmt: str, value: int) -> None:
        answer = self.download(node, index, sub, struct.pack(fmt, value))
        assert answer[0] == 0x60, f"0x{index:04X}:{sub} refused: {abort_of(answer):08X}"

    def read(self, node: int, index: int, sub: int, fmt: str) -> int:
        answer = self.upload(node, index, sub)
        assert answer[0] & 0xE3 == 0x43, f"0x{index:04X}:{sub}: {answer.hex()}"  # expedited
        return struct.unpack_from(fmt, answer, 4)[0]

    def close(self):
        self.bus.shutdown()
        self.dev.close()


def abort_of(answer: bytes) -> int | None:
    return struct.unpack_from("<I", answer, 4)[0] if answer[0] == 0x80 else None


@pytest.fixture
def wire():
    wires = []

    def make(nodes=(1,), **settings):
        w = Wire(nodes, **settings)
        wires.append(w)
        return w

    yield make
    for w in wires:
        w.close()


def statusword(w: Wire, node: int = 1) -> int:
    return w.read(node, 0x6041, 0, "<H")


def controlword(w: Wire, value: int, node: int = 1) -> None:
    w.write(node, 0x6040, 0, "<H", value)


def numbers(w: Wire, node: int = 1) -> list[int]:
    return [n for _, n, _ in w.dev.drives[node].transitions]


# ---------------------------------------------------------------- the tables
def test_the_state_machine_table_is_the_standards():
    assert {n for n, _ in TRANSITIONS.values()} == set(range(17))
    assert {s for _, s in TRANSITIONS.values()} == set(S) - {S.START}
    # the device control commands of CiA 402 (bits 7, 3, 2, 1, 0)
    assert command_in(0x06) is Event.SHUTDOWN and command_in(0x0E) is Event.SHUTDOWN
    assert command_in(0x07) is Event.SWITCH_ON
    assert command_in(0x0F) is Event.ENABLE_OPERATION
    assert command_in(0x00) is Event.DISABLE_VOLTAGE and command_in(0x04) is Event.DISABLE_VOLTAGE
    assert command_in(0x02) is Event.QUICK_STOP and command_in(0x0B) is Event.QUICK_STOP
    assert command_in(0x80) is None and command_in(0x8F) is None  # bit 7 held: no command
    assert len(COMMANDS) == 5
    # statusword state bits (6, 5, 3, 2, 1, 0) as the standard's table has them
    assert STATE_BITS[S.SWITCH_ON_DISABLED] & 0x6F == 0x40
    assert STATE_BITS[S.READY_TO_SWITCH_ON] & 0x6F == 0x21
    assert STATE_BITS[S.SWITCHED_ON] & 0x6F == 0x23
    assert STATE_BITS[S.OPERATION_ENABLED] & 0x6F == 0x27
    assert STATE_BITS[S.QUICK_STOP_ACTIVE] & 0x6F == 0x07
    assert STATE_BITS[S.FAULT_REACTION_ACTIVE] & 0x4F == 0x0F
    assert STATE_BITS[S.FAULT] & 0x4F == 0x08


def test_registered_as_the_canopen_402_simulated_device():
    assert registered_simulators()["canopen-402"] == "drivers.sim_cia402:Simulator"
    assert simulator_for("canopen-402") is Simulator
    assert {FaultKind.DRIVE_FAULT, FaultKind.HEARTBEAT_LOSS, FaultKind.BUS_WRITE_ERROR} <= (
        Simulator.faults
    )


# ---------------------------------------------------------------- NMT and heartbeat
def test_boot_up_nmt_states_and_heartbeat(wire):
    w = wire(nodes=(3, 5))
    frames = w.start()
    assert [(m.arbitration_id, bytes(m.data)) for m in frames] == [(0x703, b"\0"), (0x705, b"\0")]
    assert isinstance(w.dev, SimulatedDevice)
    w.write(3, 0x1017, 0, "<H", 100)  # heartbeat producer: 100 ms
    beats = []
    for _ in range(97):  # 0.388 s of drive time: at once, then at 0.1, 0.2, 0.3 s
        beats += [(round(w.t, 3), m) for m in w.step() if m.arbitration_id == 0x703]
    assert [t for t, _ in beats] == [0.004, 0.1, 0.2, 0.3]
    assert {bytes(m.data) for _, m in beats} == {b"\x7f"}  # pre-operational
    assert not any(m.arbitration_id == 0x705 for m in w.frames())  # 5 has no heartbeat set
    w.nmt(0x01, 3)  # start node 3 only
    assert w.dev.drives[3].nmt_state == 5 and w.dev.drives[5].nmt_state == 127
    assert (
        bytes(next(m for _ in range(30) for m in w.step() if m.arbitration_id == 0x703).data)
        == b"\x05"
    )
    w.nmt(0x02)  # stop all: only NMT and heartbeat now
    assert w.send(0x603, struct.pack("<BHB4x", 0x40, 0x1000, 0)) == []  # no SDO answer
    assert (
        bytes(next(m for _ in range(30) for m in w.step() if m.arbitration_id == 0x703).data)
        == b"\x04"
    )
    w.nmt(0x80)  # enter pre-operational: SDO again
    assert w.read(3, 0x1000, 0, "<I") == 0x00020192
    frames = w.nmt(0x82, 3)  # reset communication: boot-up, comm objects back to the EDS
    assert [(m.arbitration_id, bytes(m.data)) for m in frames] == [(0x703, b"\0")]
    assert w.read(3, 0x1017, 0, "<H") == 0
    kinds = [(e["node"], e["name"]) for e in w.dev.received() if e["kind"] == "nmt"]
    assert kinds == [(3, "start"), (3, "stop"), (5, "stop"), (3, "enter pre-operational"),
                     (5, "enter pre-operational"), (3, "reset communication")]  # fmt: skip


def test_heartbeat_loss_and_its_clearing(wire):
    w = wire()
    w.start()
    w.write(1, 0x1017, 0, "<H", 50)
    w.dev.inject(FaultSpec(kind="heartbeat_loss", joint="joint_1"))
    assert not [m for _ in range(50) for m in w.step() if m.arbitration_id == 0x701]
    assert w.read(1, 0x1000, 0, "<I")  # still answering SDO
    w.dev.clear(FaultKind.HEARTBEAT_LOSS, "joint_1")
    assert [m for _ in range(50) for m in w.step() if m.arbitration_id == 0x701]


# ---------------------------------------------------------------- SDO
def test_sdo_uploads_expedited_and_segmented(wire):
    w = wire(nodes=(2,))
    w.start()
    assert w.read(2, 0x1018, 1, "<I") == 0x00535053
    assert w.read(2, 0x1400, 1, "<I") == 0x202  # $NODEID + 0x200
    first = w.upload(2, 0x1008)  # a string longer than 4 bytes: segmented
    assert first[0] == 0x41 and struct.unpack_from("<I", first, 4)[0] == len(b"paint-drive-sim")
    text, toggle = b"", 0
    while True:
        (seg,) = w.send(0x602, bytes([0x60 | toggle << 4]) + bytes(7))
        seg = bytes(seg.data)
        assert seg[0] >> 5 == 0 and (seg[0] >> 4) & 1 == toggle
        n = (seg[0] >> 1) & 7
        text += seg[1 : 8 - n]
        toggle ^= 1
        if seg[0] & 1:
            break
    assert text == b"paint-drive-sim"
    w.upload(2, 0x1008)
    (bad,) = w.send(0x602, bytes([0x70]) + bytes(7))  # toggle 1 where 0 is due
    assert abort_of(bytes(bad.data)) == 0x05030000


@pytest.mark.parametrize(
    ("index", "sub", "data", "code"),
    [
        (0x6100, 0, b"\1\0", 0x06020000),  # no such object
        (0x1018, 7, b"\1\0\0\0", 0x06090011),  # no such sub-index
        (0x6041, 0, b"\1\0", 0x06010002),  # statusword: read only
        (0x1000, 0, b"\1\0\0\0", 0x06010002),  # device type: read only
        (0x6065, 0, b"\1\0", 0x06070013),  # 16 bits for a 32-bit object: too short
        (0x6066, 0, b"\1\0\0\0", 0x06070012),  # 32 bits for a 16-bit object: too long
        (0x60C2, 2, b"\x00", 0x06090031),  # interpolation index 0 > HighLimit -1
        (0x605A, 0, b"\xff\xff", 0x06090032),  # quick stop option -1 < LowLimit 0
        (0x6060, 0, b"\x01", 0x06090030),  # profile position: this drive runs CSP only
    ],
)
def test_sdo_writes_are_refused_with_the_standards_abort_codes(wire, index, sub, data, code):
    w = wire()
    w.start()
    answer = w.download(1, index, sub, data)
    assert answer[0] == 0x80 and answer[1:4] == struct.pack("<HB", index, sub)
    assert abort_of(answer) == code
    assert {"kind": "sdo_abort", "index": index, "abort": code}.items() <= w.dev.received()[
        -1
    ].items()


def test_block_transfer_is_refused_and_a_segmented_download_lands(wire):
    w = wire()
    w.start()
    (answer,) = w.send(0x601, struct.pack("<BHB4x", 0xC0, 0x6065, 0))
    assert abort_of(bytes(answer.data)) == 0x05040001
    (init,) = w.send(0x601, struct.pack("<BHBI", 0x21, 0x6065, 0, 4))  # segmented, 4 bytes
    assert bytes(init.data)[0] == 0x60
    (seg,) = w.send(0x601, bytes([0x00 | 3 << 1 | 1]) + struct.pack("<I", 1234) + bytes(3))
    assert bytes(seg.data)[0] == 0x20
    assert w.read(1, 0x6065, 0, "<I") == 1234


# ---------------------------------------------------------------- PDO mapping (DS301)
def test_pdo_mapping_rules(wire):
    w = wire()
    w.start()

    def refused(index, sub, fmt, value):
        return abort_of(w.download(1, index, sub, struct.pack(fmt, value)))

    # a valid PDO's mapping is not changed: invalidate it first
    assert refused(0x1A00, 0, "<B", 0) == 0x06010000
    assert refused(0x1800, 1, "<I", 0x190) == 0x06090030  # nor its COB-ID while valid
    w.write(1, 0x1800, 1, "<I", 0x80000181)
    assert refused(0x1A00, 1, "<I", 0x60640020) == 0x06010000  # entries only with sub 0 = 0
    w.write(1, 0x1A00, 0, "<B", 0)
    assert refused(0x1A00, 1, "<I", 0x60650020) == 0x06040041  # 0x6065: not mappable
    assert refused(0x1A00, 1, "<I", 0x60410020) == 0x06040041  # statusword is 16 bits
    assert refused(0x1A00, 1, "<I", 0x61000010) == 0x06020000  # no such object
    w.write(1, 0x1A00, 1, "<I", 0x60640020)
    w.write(1, 0x1A00, 2, "<I", 0x606C0020)
    w.write(1, 0x1A00, 3, "<I", 0x60F40020)
    assert refused(0x1A00, 0, "<B", 3) == 0x06040042  # 96 bits > 64
    w.write(1, 0x1A00, 0, "<B", 2)
    assert refused(0x1800, 2, "<B", 245) == 0x06090030  # reserved transmission type
    w.write(1, 0x1800, 2, "<B", 2)  # every 2nd SYNC
    w.write(1, 0x1800, 1, "<I", 0x181)
    # an RPDO maps only objects the master may write
    w.write(1, 0x1401, 1, "<I", 0x80000301)
    w.write(1, 0x1601, 0, "<B", 0)
    assert refused(0x1601, 1, "<I", 0x60640020) == 0x06040041  # position actual: read only
    w.nmt(0x01)
    tpdos = [m for _ in range(4) for m in w.sync() if m.arbitration_id == 0x181]
    assert len(tpdos) == 2 and all(len(m.data) == 8 for m in tpdos)  # the new layout


# ---------------------------------------------------------------- the 402 state machine
def test_transitions_by_number_over_sdo(wire):
    w = wire()
    w.start()
    assert numbers(w) == [0, 1] and statusword(w) & 0x4F == 0x40
    for cw, state in [
        (0x06, 0x21), (0x07, 0x23), (0x0F, 0x27), (0x07, 0x23), (0x06, 0x21), (0x00, 0x40),
        (0x06, 0x21), (0x07, 0x23), (0x00, 0x40), (0x06, 0x21), (0x0F, 0x27), (0x06, 0x21),
        (0x07, 0x23), (0x0F, 0x27), (0x00, 0x40), (0x06, 0x21), (0x02, 0x40), (0x06, 0x21),
        (0x07, 0x23), (0x02, 0x40),
    ]:  # fmt: skip
        controlword(w, cw)
        assert statusword(w) & 0x6F == state, (hex(cw), hex(statusword(w)))
    assert numbers(w) == [0, 1, 2, 3, 4, 5, 6, 7, 2, 3, 10, 2, 3, 4, 8, 3, 4, 9, 2, 7, 2, 3, 10]


def test_quick_stop_ramps_on_sync_then_disables(wire):
    w = wire()
    w.start()
    w.nmt(0x01)
    w.write(1, 0x6060, 0, "<b", 8)
    w.write(1, 0x6085, 0, "<I", 2_000_000)  # quick stop deceleration, counts/s^2
    for cw in (0x06, 0x07, 0x0F):
        controlword(w, cw)
    drive = w.dev.drives[1]
    drive.demand_velocity = 40_000.0  # moving at 40 000 counts/s when the stop comes
    controlword(w, 0x02)
    assert numbers(w)[-1] == 11 and drive.state is S.QUICK_STOP_ACTIVE
    syncs = 0
    while drive.state is S.QUICK_STOP_ACTIVE and syncs < 100:
        w.sync()
        syncs += 1
    assert numbers(w)[-1] == 12 and drive.state is S.SWITCH_ON_DISABLED
    assert syncs == pytest.approx(40_000 / 2_000_000 / P, abs=1)  # v / a, one period per SYNC


def test_fault_emcy_reaction_and_reset(wire):
    w = wire(nodes=(4,))
    w.start()
    for cw in (0x06, 0x07):
        controlword(w, cw, 4)
    frames = w.send(0x604, b"")  # a short SDO frame is not one: ignored
    assert frames == []
    w.dev.inject(FaultSpec(kind="drive_fault", joint="joint_4", emcy_code=0x4310))
    (emcy,) = [m for m in w.frames() if m.arbitration_id == 0x84]
    code, register = struct.unpack_from("<HB", emcy.data)
    assert (code, register) == (0x4310, 0x09) and len(emcy.data) == 8  # temperature class
    assert numbers(w, 4)[-2:] == [13, 14] and statusword(w, 4) & 0x4F == 0x08
    assert w.read(4, 0x603F, 0, "<H") == 0x4310 and w.read(4, 0x1001, 0, "<B") == 0x09
    controlword(w, 0x00, 4)
    frames = w.send(0x604, struct.pack("<BHBH2x", 0x2B, 0x6040, 0, 0x80))  # bit 7 edge: reset
    assert [(m.arbitration_id, bytes(m.data)) for m in frames] == [
        (0x84, bytes(8)),  # EMCY error reset
        (0x584, struct.pack("<BHB4x", 0x60, 0x6040, 0)),
    ]
    assert numbers(w, 4)[-1] == 15 and statusword(w, 4) & 0x4F == 0x40
    assert w.read(4, 0x603F, 0, "<H") == 0
    assert [e["value"] for e in w.dev.received() if e["kind"] == "controlword"] == [6, 7, 0, 0x80]


# ---------------------------------------------------------------- CSP at SYNC
def _operational(w: Wire, node: int = 1, window: int = 0xFFFFFFFF):
    w.write(node, 0x6060, 0, "<b", 8)
    w.write(node, 0x6065, 0, "<I", window)
    w.write(node, 0x6066, 0, "<H", 8)
    w.write(node, 0x1400, 2, "<B", 1)  # RPDO1 synchronous
    w.write(node, 0x1800, 2, "<B", 1)  # TPDO1 every SYNC
    w.nmt(0x01, node)


def test_csp_targets_act_at_sync_and_tpdos_answer_each_sync(wire):
    w = wire()
    w.start()
    _operational(w)
    drive = w.dev.drives[1]
    start = drive.axis.sample()[0]
    for cw in (0x06, 0x07, 0x0F):
        w.send(0x201, struct.pack("<Hi", cw, int(start)))
        (tpdo,) = [m for m in w.sync() if m.arbitration_id == 0x181]
    assert struct.unpack_from("<H", tpdo.data)[0] & 0x6F == 0x27  # enabled by RPDO at SYNC
    w.send(0x201, struct.pack("<Hi", 0x0F, int(start) + 500))
    assert drive.target == start  # synchronous RPDO: not before the SYNC
    w.sync()
    assert drive.target == start + 500
    w.sync()  # the follower reaches the previous period's demand
    (tpdo,) = [m for m in w.sync() if m.arbitration_id == 0x181]
    status, position = struct.unpack_from("<Hi", tpdo.data)
    assert position == start + 500 and status & 0x1400 == 0x1400  # follows, target reached
    w.write(1, 0x607D, 2, "<i", int(start) + 600)  # software limit: the demand is clamped
    for _ in range(10):
        w.send(0x201, struct.pack("<Hi", 0x0F, int(start) + 5000))
        w.sync()
    assert drive.axis.sample()[0] == start + 600 and statusword(w) & 0x0800
    targets = [e for e in w.dev.received() if e["kind"] == "targets"]
    assert targets[-1]["last"] == start + 5000 and targets[-1]["count"] == 10


def test_following_error_and_sync_loss_fault_the_drive(wire):
    w = wire(nodes=(1, 2))
    w.start()
    for node in (1, 2):
        _operational(w, node, window=100)
        w.write(node, 0x607F, 0, "<I", 10_000)  # 40 counts per period at most
        w.write(node, 0x2000, 0, "<H", 50)  # SYNC lost for 50 ms: fault
    for cw in (0x06, 0x07, 0x0F):  # synchronous RPDOs: one command per SYNC
        for node in (1, 2):
            w.send(0x200 + node, struct.pack("<Hi", cw, 0))
        w.sync()
    w.send(0x201, struct.pack("<Hi", 0x0F, 1_000_000))  # far beyond the follower's reach
    emcy = []
    for _ in range(8):
        w.send(0x202, struct.pack("<Hi", 0x0F, 0))
        emcy += [m for m in w.sync() if m.arbitration_id in (0x81, 0x82)]
    assert [(m.arbitration_id, struct.unpack_from("<H", m.data)[0]) for m in emcy] == [
        (0x81, 0x8611)
    ]
    emcy = [m for _ in range(20) for m in w.step() if m.arbitration_id == 0x82]  # no SYNC now
    assert [struct.unpack_from("<H", m.data)[0] for m in emcy] == [0x8130]
    assert w.dev.drives[2].state is S.FAULT


# ---------------------------------------------------------------- staged faults
def test_tpdo_drop_late_silent_and_reboot(wire):
    w = wire()
    w.start()
    _operational(w)

    def tpdos():
        return [m for m in w.sync() if m.arbitration_id == 0x181]

    assert len(tpdos()) == 1
    w.dev.inject(FaultSpec(kind="tpdo_drop", joint="joint_1", count=2))
    assert [len(tpdos()) for _ in range(3)] == [0, 0, 1]
    w.dev.inject(FaultSpec(kind="tpdo_late", joint=0, delay_cycles=2))
    assert [len(tpdos()) for _ in range(3)] == [0, 0, 1]
    w.dev.clear(FaultKind.TPDO_LATE, "joint_1")
    w.dev.inject(FaultSpec(kind="drive_silent", joint="joint_1"))
    assert tpdos() == [] and w.send(0x601, struct.pack("<BHB4x", 0x40, 0x1000, 0)) == []
    w.dev.clear(FaultKind.DRIVE_SILENT, "joint_1")
    w.dev.inject(FaultSpec(kind="drive_reboot", joint="joint_1"))
    assert [(m.arbitration_id, bytes(m.data)) for m in w.frames()] == [(0x701, b"\0")]
    drive = w.dev.drives[1]
    assert drive.state is S.SWITCH_ON_DISABLED and drive.nmt_state == 127
    assert w.read(1, 0x6060, 0, "<b") == 0  # the whole dictionary back to the EDS


def test_scheduled_faults_strike_at_drive_time(wire):
    w = wire(faults=[{"kind": "drive_fault", "joint": "joint_1", "emcy_code": 0x7121, "at_s": 0.1}])
    w.start()
    seen = [(round(w.t, 3), m.arbitration_id) for _ in range(40) for m in w.step()]
    assert seen == [(0.1, 0x81)]


def test_bus_write_error_refuses_the_senders_frames(wire):
    w = wire()
    w.start()
    w.dev.inject(FaultSpec(kind="bus_write_error", duration_s=0.02))
    with pytest.raises(can.CanOperationError):
        w.bus.send(can.Message(arbitration_id=0x80, is_extended_id=False))
    for _ in range(5):
        w.step()
    w.send(0x80)  # the window has passed
    w.dev.clear(FaultKind.BUS_WRITE_ERROR)


# ---------------------------------------------------------------- fixture settings
def test_missing_identity_refuse_and_fixed_mapping(wire):
    w = wire(nodes=(1, 2, 3), missing=["joint_2"], identity={"joint_3": (0x99, 0x402)},
             refuse=[{"joint": "joint_1", "index": 0x6065, "abort": 0x08000020}],
             fixed_mapping=["joint_3"])  # fmt: skip
    frames = w.start()
    assert sorted(m.arbitration_id for m in frames) == [0x701, 0x703]
    assert w.read(3, 0x1018, 1, "<I") == 0x99 and w.read(1, 0x1018, 1, "<I") == 0x00535053
    assert abort_of(w.download(1, 0x6065, 0, struct.pack("<I", 5))) == 0x08000020
    w.write(3, 0x1800, 1, "<I", 0x80000183)
    w.write(3, 0x1A00, 0, "<B", 0)  # acknowledged ...
    assert w.read(3, 0x1A00, 0, "<B") == 2  # ... not applied


def test_settings_naming_joints_without_a_drive_are_refused():
    from types import SimpleNamespace

    device = SimpleNamespace(joints={"joint_1": None}, bus=SimpleNamespace(interface="virtual"))
    with pytest.raises(ValueError, match="joints without a drive: joint_9"):
        Simulator.check(device, SimCia402Options(missing=["joint_9"]))
    with pytest.raises(ValueError, match="cannot stage it"):
        SimCia402Options(faults=[{"kind": "estop"}])
