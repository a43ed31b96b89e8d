"""CiA 402 over CAN, protocol level: the master's state machine on canopen's tables, bus load,
the master against the simulated drives (drivers.sim_cia402) on python-can's in-process
virtual bus (and in a second process over the loopback bus), the bus trace decoded frame by
frame, every staged fault as the master sees it, every refusal before anything moves, and
where the end of a program leaves the drives."""

from __future__ import annotations

import itertools
import json
import math
import os
import re
import struct
import subprocess
import sys
import time

import can
import numpy as np
import pytest

from drivers.canopen402.busload import cyclic_load, frame_bits
from drivers.canopen402.master import Cia402Master, JointDrive, MasterSettings, Refused
from drivers.canopen402.objects import emcy_text, sdo_abort_text
from drivers.canopen402.statemachine import State, next_controlword, state_of
from drivers.canopen402.trace import BusTrace
from drivers.sim_cia402.axes import JointScale
from drivers.sim_cia402.cia402 import PowerState
from drivers.sim_cia402.device import SimulatedDrives
from drivers.sim_cia402.options import SimCia402Options
from stack.hal.faults import FaultSpec

P = 0.004
_channels = itertools.count()


def _joint(n: int) -> JointDrive:
    return JointDrive(
        f"joint_{n}", n, 2**17, 50.0, 1 if n % 2 else -1, 1000 * n, -3.0, 3.0, 2.6, 7.0
    )


class Rig:
    """Master + simulated drives on one virtual channel; the drives answer every frame as it
    is sent and are stepped after each cycle, on the run's clock (a lock-step host)."""

    def __init__(self, n=6, faults=(), ff=True, settings=None, joints=None, **master):
        channel = f"proto{next(_channels)}"
        self.joints = joints or [_joint(k) for k in range(1, n + 1)]
        scales = [
            JointScale(j.name, j.node_id, j.counts_per_rev, j.gear_ratio, j.sign, j.zero_counts)
            for j in self.joints
        ]
        opts = SimCia402Options(motion="follower", faults=list(faults), **(settings or {}))
        self.drives = SimulatedDrives(
            {"interface": "virtual", "channel": channel}, scales, opts, clock="external",
            initial_q=[0.1 * j.node_id for j in self.joints],
        )  # fmt: skip
        self.drives.start()
        self.trace = BusTrace("can0", 1_000_000, lock_step=True)
        s = MasterSettings(period_s=P, bitrate=1_000_000, velocity_feedforward=ff, **master)
        self.master = Cia402Master(
            can.Bus(interface="virtual", channel=channel), self.joints, s, self.trace
        )
        self.k = 0

    def start(self):
        self.master.configure()
        self.master.prepare()
        self.master.start_cyclic(0.0)
        self.q0 = self.master.positions()

    def cycle(self, q=None, v=None):
        m, t = self.master, self.k * P
        m.pump(t)
        m.supervise(t)
        cmd = m.positions() if q is None else q
        m.write(t, cmd, v)
        m.sync(t)
        self.drives.step(t)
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


# ---------------------------------------------------------------- the master's state machine
def test_statuswords_and_controlwords_on_canopens_tables():
    for word, state in [
        (0x0250, State.SWITCH_ON_DISABLED), (0x0231, State.READY_TO_SWITCH_ON),
        (0x0233, State.SWITCHED_ON), (0x1637, State.OPERATION_ENABLED),
        (0x0217, State.QUICK_STOP_ACTIVE), (0x021F, State.FAULT_REACTION_ACTIVE),
        (0x0218, State.FAULT), (0x0200, State.NOT_READY_TO_SWITCH_ON),
    ]:  # fmt: skip
        assert state_of(word) is state, hex(word)
    up = State.OPERATION_ENABLED
    assert next_controlword(State.SWITCH_ON_DISABLED, up, 0) == 0x06  # 2
    assert next_controlword(State.READY_TO_SWITCH_ON, up, 0) == 0x07  # 3
    assert next_controlword(State.SWITCHED_ON, up, 0) == 0x0F  # 4
    assert next_controlword(State.OPERATION_ENABLED, State.SWITCHED_ON, 0x0F) == 0x07  # 5
    # the master never enables without being asked; a fault resets only on the way up
    assert next_controlword(State.SWITCHED_ON, State.SWITCHED_ON, 0x07) == 0x07
    assert next_controlword(State.FAULT, State.SWITCHED_ON, 0) == 0x00
    assert next_controlword(State.FAULT, up, 0) == 0x80
    assert next_controlword(State.FAULT, up, 0x80) == 0x00
    off = State.SWITCH_ON_DISABLED
    assert next_controlword(State.OPERATION_ENABLED, off, 0x0F) == 0x02  # 11
    assert next_controlword(State.QUICK_STOP_ACTIVE, off, 0x02) == 0x02  # the ramp ends: 12
    assert next_controlword(State.SWITCHED_ON, off, 0x07) == 0x00  # 10
    assert next_controlword(State.QUICK_STOP_ACTIVE, up, 0x02) == 0x00  # out, then up again


def test_texts_name_the_meaning():
    assert emcy_text(0x8611) == "following error"
    assert emcy_text(0x7121) == "motor blocked"
    assert emcy_text(0x3210) == "DC link over-voltage"
    assert emcy_text(0xFF42) == "device specific error"  # canopen's class names
    assert emcy_text(0x2399) == "current error"
    assert sdo_abort_text(0x06020000) == "Object does not exist"  # canopen's texts
    assert sdo_abort_text(0x06090030) == "Value range of parameter exceeded"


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
    rig.master.pump(rig.k * P)  # the last SYNC's answers (the next read would decode them)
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
    # NMT start comes with activate (prepare), after every SDO of configure
    starts = [i for i, (_, cid, d, _) in enumerate(tx) if cid == 0 and d[0] == 0x01]
    mappings = [i for i, (_, cid, d, _) in enumerate(tx) if cid == 0x601 and d[1:3] == b"\x01\x18"]
    assert min(starts) > max(mappings)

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
    "drive_fault": (
        {"kind": "drive_fault", "joint": "joint_3", "emcy_code": 0x7121},
        r"joint_3 \(node 3\): EMCY 0x7121 motor blocked",
    ),
    "heartbeat": (
        {"kind": "heartbeat_loss", "joint": "joint_2"},
        r"joint_2 \(node 2\): no heartbeat for 0\.1\d\d s",
    ),
    "silent": (
        {"kind": "drive_silent", "joint": "joint_4"},
        r"joint_4 \(node 4\): no TPDO for 2 SYNCs",
    ),
    "tpdo_drop": (
        {"kind": "tpdo_drop", "joint": "joint_5"},
        r"joint_5 \(node 5\): no TPDO for 2 SYNCs",
    ),
    "tpdo_late": (
        {"kind": "tpdo_late", "joint": "joint_6", "delay_cycles": 3},
        r"joint_6 \(node 6\): no TPDO for 2 SYNCs",
    ),
    "reboot": ({"kind": "drive_reboot", "joint": "joint_1"}, r"joint_1 \(node 1\): drive rebooted"),
}


@pytest.mark.parametrize("name", FAULTS)
def test_injected_fault_becomes_a_joint_fault(rig_factory, name):
    fault, pattern = FAULTS[name]
    rig = rig_factory(n=6, faults=[FaultSpec(**fault, at_s=0.2)])
    rig.start()
    rig.enable()
    for _ in range(150):
        rig.cycle(rig.q0)
        if rig.master.fault():
            break
    assert rig.master.fault() is not None, name
    assert re.search(pattern, rig.master.fault()), rig.master.fault()
    assert rig.k * P < 0.2 + 0.25  # found within a few cycles (heartbeat: 1.5 x 100 ms)


def test_one_dropped_tpdo_is_tolerated(rig_factory):
    rig = rig_factory(n=2, faults=[FaultSpec(kind="tpdo_drop", joint="joint_1", at_s=0.1, count=1)])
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
    assert rig.drives.drives[1].state is PowerState.FAULT
    assert rig.drives.drives[2].state is PowerState.OPERATION_ENABLED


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
    fault = FaultSpec(kind="drive_fault", joint="joint_1", at_s=0.05, emcy_code=0x4310)
    rig = rig_factory(n=1, faults=[fault])
    rig.start()
    rig.enable()
    for _ in range(30):
        rig.cycle(rig.q0)
    assert "0x4310 drive over-temperature" in rig.master.fault()
    rig.master.pump(rig.k * P)  # the last SYNC's answers first (still FAULT)
    rig.master.clear_faults()
    rig.enable(cycles=20)
    numbers = [n for _, n, _ in rig.drives.drives[1].transitions]
    assert numbers[-7:] == [13, 14, 15, 2, 3, 4] or numbers[-6:] == [13, 14, 15, 2, 3, 4]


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
        rig.drives.step((rig.k + k) * P)
    drive = rig.drives.drives[1]
    assert drive.state is PowerState.FAULT and drive.error_code == 0x8130


# ---------------------------------------------------------------- refusals before moving
REFUSALS = {
    "missing": ({"missing": ["joint_3"]}, {}, r"joint_3 \(node 3\): no boot-up within 0\.3 s"),
    "identity": (
        {"identity": {"joint_2": (0x1234, 0x402)}},
        {"vendor_id": 0x00535053},
        r"joint_2 \(node 2\): identity 0x1018 is vendor 0x00001234",
    ),
    "sdo": (
        {"refuse": [{"joint": "joint_4", "index": 0x6065}]},
        {},
        r"joint_4 \(node 4\): SDO write 0x6065:00 = \d+ refused: abort 0x06090030 Value range",
    ),
    "mapping": (
        {"refuse": [{"joint": "joint_5", "index": 0x1A01, "subindex": 1, "abort": 0x06040041}]},
        {},
        r"joint_5 \(node 5\): TPDO2 mapping refused: abort 0x06040041 Object cannot be mapped",
    ),
    "readback": (
        {"fixed_mapping": ["joint_6"]},
        {},
        r"joint_6 \(node 6\): RPDO2 read back maps nothing, expected 0x60B1/32",
    ),
}


@pytest.mark.parametrize("name", REFUSALS)
def test_refused_before_anything_moves(rig_factory, name):
    settings, joint_kw, pattern = REFUSALS[name]
    joints = [
        JointDrive(**{**_joint(k).__dict__, **(joint_kw if k == 2 else {})}) for k in range(1, 7)
    ]
    rig = rig_factory(joints=joints, settings=settings, boot_timeout_s=0.3)
    with pytest.raises(Refused, match=pattern) as info:
        rig.master.configure()
    assert "\n" not in str(info.value)
    for drive in rig.drives.drives.values():
        assert drive.state is PowerState.SWITCH_ON_DISABLED and drive.nmt_state != 5


def test_shut_down_leaves_every_drive_switch_on_disabled_and_pre_operational(rig_factory):
    """The end of a program as the master sends it: a drive holding torque is quick-stopped
    (11, then 12 when its ramp ends), one switched on but standing is switched off (10, the
    state a refusal at preflight leaves), then NMT pre-operational (or stopped); the drives'
    records show it."""
    rig = rig_factory(n=2)
    rig.start()
    rig.enable()
    rig.master.start_notifier()
    rig.drives.run_free()  # no more SYNCs: the ramps run on the drives' own clock
    assert rig.master.shut_down() == []
    for drive in rig.drives.drives.values():
        assert drive.state is PowerState.SWITCH_ON_DISABLED and drive.nmt_state == 0x7F
        assert [n for _, n, _ in drive.transitions][-2:] == [11, 12]
    rig.master.prepare()  # activate again: NMT operational, SWITCHED ON
    assert {d.state for d in rig.drives.drives.values()} == {PowerState.SWITCHED_ON}
    assert rig.master.shut_down("STOPPED") == []
    for drive in rig.drives.drives.values():
        assert drive.state is PowerState.SWITCH_ON_DISABLED and drive.nmt_state == 0x04
        assert [n for _, n, _ in drive.transitions][-1] == 10
    nmt = [(e["node"], e["name"]) for e in rig.drives.received() if e["kind"] == "nmt"]
    assert nmt[-6:] == [(1, "enter pre-operational"), (2, "enter pre-operational"),
                        (1, "start"), (2, "start"), (1, "stop"), (2, "stop")]  # fmt: skip


# ---------------------------------------------------------------- drives in a second process
def test_drives_in_a_second_process_over_the_loopback_bus(tmp_path):
    """``python -m drivers.sim_cia402`` serves the bus on 127.0.0.1 (python-can-remote on a
    virtual channel, an ephemeral port); the master connects as a ``remote`` client, as the
    stack does to the virtual cell."""
    ready = tmp_path / "ready.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "drivers.sim_cia402", "--serve", "127.0.0.1:0",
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
        trace = BusTrace("loopback", 1_000_000, lock_step=False)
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
        deadline = time.monotonic() + 10  # a loaded host's drive process may lag its bus
        while master.enabled() and time.monotonic() < deadline:
            t = time.monotonic() - t0
            master.pump(t)
            master.write(t, master.positions(), None)
            master.sync(t)
            time.sleep(P)
        master.pump(time.monotonic() - t0)
        assert not master.enabled()
        print(f"SYNC -> 12 TPDO round trip p50 {np.percentile(rtt, 50) * 1e3:.2f} ms")
        quiet = time.monotonic()  # the answers still in flight, into the trace
        while time.monotonic() - quiet < 0.5:
            msg = master.bus.recv(0.05)
            if msg is not None:
                master._receive(msg)
                quiet = time.monotonic()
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
