"""CiA 402 over CAN, protocol level: the state machine table, bus load, the master against
the simulated drives on python-can's in-process virtual bus (and in a second process over
the loopback bus), the bus trace decoded frame by frame, every injected fault as the master
sees it, and every refusal before anything moves."""

from __future__ import annotations

import itertools
import json
import math
import os
import struct
import subprocess
import sys
import time

import can
import numpy as np
import pytest

from drivers.canopen402 import faults as f
from drivers.canopen402.busload import cyclic_load, frame_bits
from drivers.canopen402.master import Cia402Master, JointDrive, MasterSettings, Refused
from drivers.canopen402.objects import emcy_text, sdo_abort_text
from drivers.canopen402.simdrive import FollowerAxis, SimulatedDrive, SimulatedDrives
from drivers.canopen402.statemachine import (
    STATUS_PATTERN,
    TRANSITIONS,
    Command,
    State,
    command_of,
    find_transition,
    next_controlword,
    state_of,
)
from drivers.canopen402.trace import BusTrace

P = 0.004
_channels = itertools.count()


def _joint(n: int) -> JointDrive:
    return JointDrive(
        f"joint_{n}", n, 2**17, 50.0, 1 if n % 2 else -1, 1000 * n, -3.0, 3.0, 2.6, 7.0
    )


class Rig:
    """Master + simulated drives on one virtual channel, pumped in simulated time."""

    def __init__(self, n=6, faults=(), ff=True, drive_kw=None, joints=None, **settings):
        channel = f"proto{next(_channels)}"
        self.joints = joints or [_joint(k) for k in range(1, n + 1)]
        drive_kw = drive_kw or {}
        axes = {j.node_id: FollowerAxis(j.to_counts(0.1 * j.node_id)) for j in self.joints}
        drives = [
            SimulatedDrive(j.node_id, axes[j.node_id], **drive_kw.get(j.node_id, {}))
            for j in self.joints
            if drive_kw.get(j.node_id) != "missing"
        ]
        self.drives = SimulatedDrives(can.Bus(interface="virtual", channel=channel), drives, faults)
        self.drives.start_thread(lambda: 0.0)
        self.trace = BusTrace("can0", 1_000_000, simulated_time=True)
        s = MasterSettings(period_s=P, bitrate=1_000_000, velocity_feedforward=ff, **settings)
        self.master = Cia402Master(
            can.Bus(interface="virtual", channel=channel), self.joints, s, self.trace
        )
        self.k = 0

    def start(self):
        self.master.configure()
        self.master.prepare()
        self.drives.stop_thread()
        self.master.start_cyclic(0.0)
        self.q0 = self.master.positions()

    def cycle(self, q=None, v=None):
        m, t = self.master, self.k * P
        m.pump(t)
        m.supervise(t)
        cmd = m.positions() if q is None else q
        m.write(t, cmd, v)
        m.sync(t)
        self.drives.pump(t)
        m.pump(t)  # simulated time: the answers to this SYNC are decoded in this cycle
        self.k += 1

    def enable(self, cycles=10):
        self.master.request(State.OPERATION_ENABLED)
        for _ in range(cycles):
            self.cycle(self.q0)
            if self.master.enabled():
                return
        raise AssertionError(f"not enabled: {self.master.fault()}")

    def close(self):
        self.master.close()
        self.drives.close()


@pytest.fixture
def rig_factory():
    rigs = []

    def make(**kw):
        rig = Rig(**kw)
        rigs.append(rig)
        return rig

    yield make
    for rig in rigs:
        rig.close()


# ---------------------------------------------------------------- state machine table
def test_state_machine_table_covers_the_standard():
    numbers = {t.number for t in TRANSITIONS}
    assert numbers == set(range(17))
    reached = {t.target for t in TRANSITIONS}
    assert reached == set(State) - {State.START}
    for state, (pattern, _mask) in STATUS_PATTERN.items():
        assert state_of(pattern | 0x0210) is state  # + voltage enabled / remote bits
    assert command_of(0x06) is Command.SHUTDOWN
    assert command_of(0x07) is Command.SWITCH_ON
    assert command_of(0x0F) is Command.ENABLE_OPERATION
    assert command_of(0x02) is Command.QUICK_STOP
    assert command_of(0x00) is Command.DISABLE_VOLTAGE
    assert find_transition(State.OPERATION_ENABLED, Command.QUICK_STOP).number == 11
    assert find_transition(State.FAULT, Command.FAULT_RESET).number == 15
    # the master never enables without being asked; a fault resets only on the way up
    assert next_controlword(State.SWITCHED_ON, State.SWITCHED_ON, 0x07) == 0x07
    assert next_controlword(State.FAULT, State.SWITCHED_ON, 0) == 0x00
    assert next_controlword(State.FAULT, State.OPERATION_ENABLED, 0) == 0x80
    assert next_controlword(State.FAULT, State.OPERATION_ENABLED, 0x80) == 0x00
    assert next_controlword(State.OPERATION_ENABLED, State.SWITCH_ON_DISABLED, 0x0F) == 0x02


def test_texts_name_the_meaning():
    assert emcy_text(0x8611) == "following error"
    assert emcy_text(0x7121) == "motor blocked"
    assert emcy_text(0x3210) == "DC link over-voltage"
    assert emcy_text(0xFF42) == "manufacturer specific"
    assert emcy_text(0x2399) == "current error"
    assert "does not exist" in sdo_abort_text(0x06020000)
    assert "value range" in sdo_abort_text(0x06090030)


# ---------------------------------------------------------------- bus load
def test_bus_load_figures():
    assert frame_bits(0) == 55  # SYNC, stuffing worst case
    assert frame_bits(8, worst_case=False) == 111
    six = lambda ff: [[6, 6] + ([4, 4] if ff else []) for _ in range(6)]  # noqa: E731
    assert cyclic_load(six(False), 0.004, 1_000_000).fraction == pytest.approx(0.359, abs=0.001)
    assert cyclic_load(six(True), 0.004, 1_000_000).fraction == pytest.approx(0.644, abs=0.001)
    assert cyclic_load(six(False), 0.001, 1_000_000).fraction > 1.0


def test_bus_load_over_the_limit_is_refused_before_the_bus_is_touched():
    m = Cia402Master(
        can.Bus(interface="virtual", channel="load-refusal"),
        [_joint(k) for k in range(1, 7)],
        MasterSettings(period_s=0.001, bitrate=1_000_000),
    )
    with pytest.raises(Refused, match=r"bus load 2\d\d% .* second bus"):
        m.configure()
    m.close()


# ---------------------------------------------------------------- a whole session, traced
def _decode(frames):
    """(t, id, data, rx) of a candump log read back by python-can."""
    return [(m.timestamp, m.arbitration_id, bytes(m.data), m.is_rx) for m in frames]


def test_trace_shows_configuration_state_machine_and_one_frame_per_node_per_sync(
    rig_factory, tmp_path
):
    rig = rig_factory(n=6)
    rig.start()
    for _ in range(3):  # holding SWITCHED ON first
        rig.cycle()
    rig.enable()
    for k in range(100):
        rig.cycle(rig.q0 + 0.05 * math.sin(k * P * 3), np.full(6, 0.0))
    rig.master.request(State.SWITCH_ON_DISABLED)
    for _ in range(10):
        rig.cycle()
    assert not rig.master.enabled() and rig.master.fault() is None
    path = rig.trace.write(tmp_path / "bus_trace.log")
    frames = _decode(can.LogReader(str(path)))
    assert len(frames) == len(rig.trace)
    nodes = range(1, 7)
    tx = [fr for fr in frames if not fr[3]]
    # NMT: reset communication, then start, per node; boot-up answered
    nmt = [(d[0], d[1]) for _, cid, d, _ in tx if cid == 0]
    for n in nodes:
        assert (0x82, n) in nmt and (0x01, n) in nmt
        assert nmt.index((0x82, n)) < nmt.index((0x01, n))
    assert all(any(cid == 0x700 + n and d == b"\x00" for _, cid, d, rx in frames) for n in nodes)

    # SDO configuration: expedited downloads (client -> server 0x600 + id)
    def downloads(n):
        out = {}
        for _, cid, d, _ in tx:
            if cid == 0x600 + n and d[0] & 0xE0 == 0x20:
                index, sub = struct.unpack_from("<HB", d, 1)
                size = 4 - ((d[0] >> 2) & 3) if d[0] & 0x01 else 4
                out.setdefault((index, sub), []).append(int.from_bytes(d[4 : 4 + size], "little"))
        return out

    for n in nodes:
        w = downloads(n)
        assert w[(0x6060, 0)] == [8]
        assert w[(0x60C2, 1)] == [4] and w[(0x60C2, 2)] == [0xFD]  # 4 x 10^-3 s
        assert w[(0x1017, 0)] == [100]
        assert (0x607D, 1) in w and (0x607D, 2) in w and (0x6065, 0) in w and (0x607F, 0) in w
        assert w[(0x1600, 1)][-1] == 0x60400010 and w[(0x1600, 2)][-1] == 0x607A0020
        assert w[(0x1A00, 1)][-1] == 0x60410010 and w[(0x1A00, 2)][-1] == 0x60640020
        assert w[(0x1801, 2)][-1] == 1 and w[(0x1800, 2)][-1] == 1  # on every SYNC
        # state machine by SDO in prepare: shutdown, switch on
        assert w[(0x6040, 0)][-2:] == [0x06, 0x07]

    # cyclic: controlword sequence per node in the RPDOs, statusword answers in the TPDOs
    syncs = [t for t, cid, _, rx in frames if cid == 0x80 and not rx]
    assert len(syncs) == rig.k
    assert np.allclose(np.diff(syncs), P, atol=2e-6)  # candump: 1 us
    for n in nodes:
        cws = [struct.unpack_from("<H", d)[0] for _, cid, d, rx in tx if cid == 0x200 + n]
        seq = [c for c, _ in itertools.groupby(cws)]
        assert seq == [0x07, 0x0F, 0x02, 0x00], seq
        sws = [
            state_of(struct.unpack_from("<H", d)[0])
            for _, cid, d, rx in frames
            if rx and cid == 0x180 + n
        ]
        states = [s for s, _ in itertools.groupby(sws)]
        assert states == [
            State.SWITCHED_ON,
            State.OPERATION_ENABLED,
            State.QUICK_STOP_ACTIVE,
            State.SWITCH_ON_DISABLED,
        ] or states == [State.SWITCHED_ON, State.OPERATION_ENABLED, State.SWITCH_ON_DISABLED]
    # one RPDO (x2 with feed-forward) before and one TPDO (x2) after each SYNC, per node
    edges = [t for t in syncs] + [math.inf]
    for a, b in itertools.pairwise(edges):
        window = [(cid, rx) for t, cid, _, rx in frames if a < t < b]
        for n in nodes:
            assert window.count((0x180 + n, True)) == 1
            assert window.count((0x280 + n, True)) == 1
            if b is not math.inf:
                assert window.count((0x200 + n, False)) == 1
                assert window.count((0x300 + n, False)) == 1
    report = rig.master.report()
    assert report["joint_1"]["tpdo_age_max_s"] == pytest.approx(P)
    assert 0 < report["joint_1"]["following_error_max_rad"] < 0.01


# ---------------------------------------------------------------- faults seen by the master
FAULTS = {
    "drive_fault": (f.DriveFault(3, 0.2, 0x7121), r"joint_3 \(node 3\): EMCY 0x7121 motor blocked"),
    "heartbeat": (f.HeartbeatStop(2, 0.2), r"joint_2 \(node 2\): no heartbeat for 0\.1\d\d s"),
    "silent": (f.NodeSilent(4, 0.2), r"joint_4 \(node 4\): no TPDO for 2 SYNCs"),
    "tpdo_drop": (f.TpdoDrop(5, 0.2, None), r"joint_5 \(node 5\): no TPDO for 2 SYNCs"),
    "tpdo_late": (f.TpdoLate(6, 0.2, 3), r"joint_6 \(node 6\): no TPDO for 2 SYNCs"),
    "reboot": (f.NodeReboot(1, 0.2), r"joint_1 \(node 1\): drive rebooted"),
}


@pytest.mark.parametrize("name", FAULTS)
def test_injected_fault_becomes_a_joint_fault(rig_factory, name):
    fault, pattern = FAULTS[name]
    rig = rig_factory(n=6, faults=[fault])
    rig.start()
    rig.enable()
    for _ in range(150):
        rig.cycle(rig.q0)
        if rig.master.fault():
            break
    assert rig.master.fault() is not None, name
    assert __import__("re").search(pattern, rig.master.fault()), rig.master.fault()
    assert rig.k * P < 0.2 + 0.25  # found within a few cycles (heartbeat: 1.5 x 100 ms)


def test_one_dropped_tpdo_is_tolerated(rig_factory):
    rig = rig_factory(n=2, faults=[f.TpdoDrop(1, 0.1, 1)])
    rig.start()
    rig.enable()
    for _ in range(60):
        rig.cycle(rig.q0)
    assert rig.master.fault() is None
    assert rig.master.report()["joint_1"]["tpdo_age_max_s"] == pytest.approx(2 * P)


def test_following_error_faults_the_drive_with_emcy(rig_factory):
    rig = rig_factory(n=2, following_error_window_rad=0.01, following_error_timeout_ms=8)
    rig.start()
    rig.enable()
    jump = rig.q0 + np.array([0.5, 0.0])  # beyond the follower's reach in one cycle
    for _ in range(20):
        rig.cycle(jump)
    assert "EMCY 0x8611 following error" in rig.master.fault()
    assert rig.drives.drives[1].state is State.FAULT
    assert rig.drives.drives[2].state is State.OPERATION_ENABLED


def test_software_limit_clamps_the_demand(rig_factory):
    j = JointDrive("joint_1", 1, 2**17, 50.0, 1, 0, -0.5, 0.5, 10.0, 100.0)
    rig = rig_factory(joints=[j])
    rig.start()
    rig.enable()
    for k in range(500):  # a slow ramp past the upper limit (0.5 rad)
        rig.cycle(np.minimum(rig.q0 + 0.5 * k * P, 0.9))
    drive = rig.drives.drives[1]
    assert j.to_rad(drive.axis.position) == pytest.approx(0.5, abs=1e-4)
    assert drive.statusword() & (1 << 11)
    assert rig.master.fault() is None  # clamped, not faulted: the demand stays reachable


def test_fault_reset_walks_back_to_enabled(rig_factory):
    rig = rig_factory(n=1, faults=[f.DriveFault(1, 0.05, 0x4310)])
    rig.start()
    rig.enable()
    for _ in range(30):
        rig.cycle(rig.q0)
    assert "0x4310 drive over-temperature" in rig.master.fault()
    rig.master.clear_faults()
    rig.enable(cycles=20)
    states = [e for _, e in rig.drives.drives[1].events if e[:2].strip(":").isdigit()]
    assert [s.split(":")[0] for s in states][-6:] == ["13", "14", "15", "2", "3", "4"]


def test_bus_write_error_is_a_failed_write_not_an_exception(rig_factory):
    rig = rig_factory(n=1)
    rig.start()
    rig.enable()

    def refuse(msg, timeout=None):
        raise can.CanOperationError("TX queue full")

    rig.master.bus.send = refuse
    assert "CAN bus write failed: TX queue full" in rig.master.write(0.0, rig.q0, None)
    assert "CAN bus write failed" in rig.master.fault()


def test_sync_loss_watchdog_stops_the_drive(rig_factory):
    rig = rig_factory(n=1, sync_loss_timeout_ms=50)
    rig.start()
    rig.enable()
    for k in range(30):  # master gone: nobody sends SYNC; the drive lives on its own clock
        rig.drives.pump((rig.k + k) * P)
    drive = rig.drives.drives[1]
    assert drive.state is State.FAULT and drive.error_code == 0x8130


# ---------------------------------------------------------------- refusals before moving
REFUSALS = {
    "missing": ({3: "missing"}, {}, r"joint_3 \(node 3\): no boot-up within 0\.3 s"),
    "identity": (
        {2: {"identity": (0x1234, 0x402)}},
        {"vendor_id": 0x00535053},
        r"joint_2 \(node 2\): identity 0x1018 is vendor 0x00001234",
    ),
    "sdo": (
        {4: {"refuse": {(0x6065, 0): 0x06090030}}},
        {},
        r"joint_4 \(node 4\): SDO write 0x6065:00 = \d+ refused: abort 0x06090030 value range",
    ),
    "mapping": (
        {5: {"refuse": {(0x1A01, 1): 0x06040041}}},
        {},
        r"joint_5 \(node 5\): TPDO2 mapping refused: abort 0x06040041 object cannot be mapped",
    ),
    "readback": (
        {6: {"fixed_mapping": True}},
        {},
        r"joint_6 \(node 6\): RPDO2 read back maps nothing, expected 0x60B1/32",
    ),
}


@pytest.mark.parametrize("name", REFUSALS)
def test_refused_before_anything_moves(rig_factory, name):
    drive_kw, joint_kw, pattern = REFUSALS[name]
    joints = [
        JointDrive(**{**_joint(k).__dict__, **(joint_kw if k == 2 else {})}) for k in range(1, 7)
    ]
    rig = rig_factory(joints=joints, drive_kw=drive_kw, boot_timeout_s=0.3)
    with pytest.raises(Refused, match=pattern) as info:
        rig.master.configure()
    assert "\n" not in str(info.value)
    for drive in rig.drives.drives.values():
        assert drive.state is State.SWITCH_ON_DISABLED and drive.nmt_state != 5


# ---------------------------------------------------------------- drives in a second process
def test_drives_in_a_second_process_over_the_loopback_bus(tmp_path):
    """simdrive serves the bus on 127.0.0.1 (python-can-remote on a virtual channel, an
    ephemeral port); the master connects as a ``remote`` client, as the stack does to the
    virtual cell."""
    ready = tmp_path / "ready.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "drivers.canopen402.simdrive", "--serve", "127.0.0.1:0",
         "--nodes", "1,2,3,4,5,6", "--ready-file", str(ready)],
        env={**os.environ}, stdout=subprocess.DEVNULL,
    )  # fmt: skip
    master = None
    try:
        deadline = time.monotonic() + 20
        while not ready.exists():
            assert proc.poll() is None and time.monotonic() < deadline, "drive process failed"
            time.sleep(0.05)
        served = json.loads(ready.read_text())
        assert served["interface"] == "remote"
        assert served["channel"].startswith("ws://127.0.0.1:"), served
        joints = [_joint(k) for k in range(1, 7)]
        trace = BusTrace("loopback", 1_000_000, simulated_time=False)
        master = Cia402Master(
            can.Bus(**served),
            joints,
            # a shared 2-core VM stalls a process for up to ~0.1 s now and then: supervise
            # with margins here (the supervision itself is tested in simulated time above)
            MasterSettings(
                period_s=P, bitrate=1_000_000, heartbeat_ms=1000, tpdo_max_age_cycles=50
            ),
            trace,
        )
        master.configure()
        master.prepare()
        master.start_cyclic(0.0)
        q0 = master.positions()
        master.request(State.OPERATION_ENABLED)
        rtt = []
        t0 = time.monotonic()
        for k in range(250):  # 1 s in real time
            t = time.monotonic() - t0
            master.pump(t)
            master.supervise(t)
            master.write(t, q0 + 0.02 * math.sin(t), None)
            sent = time.perf_counter()
            master.sync(t)
            got = 0
            while got < 12 and time.perf_counter() - sent < P * 0.9:  # wait for the answers
                msg = master.bus.recv(0.0005)
                if msg is not None:
                    master._receive(msg)
                    got += (msg.arbitration_id & 0x780) in (0x180, 0x280)
            if got == 12:
                rtt.append(time.perf_counter() - sent)
            time.sleep(max(0.0, (k + 1) * P - (time.monotonic() - t0)))
        assert master.enabled() and master.fault() is None, master.fault()
        assert np.abs(master.positions() - q0).min() > 0.005  # every drive followed
        assert rtt, "no SYNC was answered by all six drives within the period"
        master.request(State.SWITCH_ON_DISABLED)
        for _ in range(10):
            t = time.monotonic() - t0
            master.pump(t)
            master.write(t, master.positions(), None)
            master.sync(t)
            time.sleep(P)
        master.pump(time.monotonic() - t0)
        assert not master.enabled()
        print(f"SYNC -> 12 TPDO round trip p50 {np.percentile(rtt, 50) * 1e3:.2f} ms")
        frames = list(can.LogReader(str(trace.write(tmp_path / "loopback.log"))))
        syncs = [m for m in frames if m.arbitration_id == 0x80]
        assert syncs and not any(m.is_rx for m in syncs)  # sent, never received back
        assert len([m for m in frames if m.arbitration_id == 0x181]) >= len(syncs) - 5

        proc.kill()  # the drives' process dies: the bus is gone, and the master says so
        proc.wait(10)
        deadline = time.monotonic() + 5
        while master.fault() is None and time.monotonic() < deadline:
            master.pump(time.monotonic() - t0)
            time.sleep(0.01)
        assert "CAN bus receive failed" in (master.fault() or ""), master.fault()
    finally:
        if master is not None:
            master.close()
        proc.terminate()
        proc.wait(10)
