"""canopen-402 behind the HAL: the executor streams a sweep to simulated CiA 402 drives on the
in-process virtual bus (valve and cell I/O on the fake driver); every injected fault and
Ctrl-C mid-stroke ends in the executor's safe stop with the valve closed and the drives
halted then disabled; every start-up refusal is one line before anything moves; the
``spraystack run`` path writes the bus trace and the per-joint figures into run.json."""

from __future__ import annotations

import itertools
import json
import os
import signal
from pathlib import Path

import can
import numpy as np
import pytest

from drivers.canopen402.backend import CanOpen402Backend
from drivers.canopen402.options import CanOpen402Options
from drivers.canopen402.statemachine import POWERED, State
from stack.errors import ConfigError
from stack.hal.executor import Executor
from stack.hal.fake import FakeBackend, FakeOptions
from stack.hal.interfaces import CellBackend, DriverContext
from stack.hal.registry import driver_class
from stack.motion.robot import builtin_robot_yaml, load_robot_description
from stack.motion.trajectory import TrajectoryFile

PAINT6 = load_robot_description(builtin_robot_yaml("paint6"))
DT = 0.004
ROOT = Path(__file__).resolve().parents[1]
_channels = itertools.count()


def sweep(duration_s=2.0, valve_s=(0.6, 1.4)) -> TrajectoryFile:
    t = np.arange(int(round(duration_s / DT)) + 1) * DT
    q = np.tile(PAINT6.home, (len(t), 1))
    qd = np.zeros_like(q)
    q[:, 0] += 0.2 * 0.5 * (1 - np.cos(np.pi * t / duration_s))
    qd[:, 0] = 0.2 * 0.5 * np.pi / duration_s * np.sin(np.pi * t / duration_s)
    valve = (t >= valve_s[0] - 1e-9) & (t < valve_s[1] - 1e-9)
    return TrajectoryFile(PAINT6.robot_id, PAINT6.joint_names, DT, t, q, qd, valve)


def joints(**override) -> dict:
    out = {}
    for k, name in enumerate(PAINT6.joint_names, start=1):
        out[name] = {
            "node_id": k,
            "counts_per_rev": 2**20,
            "gear_ratio": 100,
            "sign": -1 if k % 2 == 0 else 1,
            "zero_counts": 1000 * k,
            **override.get(name, {}),
        }
    return out


def can_options(simulate=None, **kw) -> dict:
    return {
        "bus": {"interface": "virtual", "channel": f"hal{next(_channels)}", "bitrate": 1_000_000},
        "joints": joints(),
        "simulate": {"motion": "follower", **(simulate or {})},
        **kw,
    }


def cell(tmp_path, **kw) -> tuple[CellBackend, CanOpen402Backend]:
    traj = sweep()
    ctx = DriverContext(robot=PAINT6, control_period_s=DT, initial_q=traj.q[0], log_dir=tmp_path)
    arm = CanOpen402Backend.create(CanOpen402Options.model_validate(can_options(**kw)), ctx)
    fake = FakeBackend.create(FakeOptions(), ctx)
    cb = CellBackend({"arm": arm, "valve": fake, "io": fake})
    return cb, arm


def ready(tmp_path, **kw):
    cb, arm = cell(tmp_path, **kw)
    r = cb.configure()
    assert r, r.error
    r = cb.activate()
    assert r, r.error
    return cb, arm


def events(log_dir: Path) -> list[dict]:
    return [json.loads(x) for x in (log_dir / "events.jsonl").read_text().splitlines()]


@pytest.fixture
def closing():
    cells = []
    yield cells.append
    for c in cells:
        c.close()


def test_registered_by_entry_point():
    assert driver_class("canopen-402") is CanOpen402Backend


def test_executor_completes_a_sweep_and_the_trace_has_one_sync_per_cycle(tmp_path, closing):
    cb, arm = ready(tmp_path, simulate={"lag_s": 0.004})
    closing(cb)
    step, calls = cb.cycle, {"n": 0}

    def counted(t, period):
        calls["n"] += 1
        return step(t, period)

    cb.cycle = counted
    s = Executor(cb, sweep(), log_dir=tmp_path).run()
    assert s.completed, s.stop_reason
    report = cb.run_report()["canopen-402"]
    assert report["bus_trace"] == "bus_trace.log"
    frames = list(can.LogReader(str(tmp_path / "bus_trace.log")))
    syncs = [m.timestamp for m in frames if m.arbitration_id == 0x80 and not m.is_rx]
    assert len(syncs) == calls["n"] >= s.cycles  # enable / disable cycles are SYNCs too
    assert np.allclose(np.diff(syncs), DT, atol=2e-6)  # simulated time: the 4 ms period
    per_sync = {}
    last = None
    for m in frames:
        if m.arbitration_id == 0x80 and not m.is_rx:
            last = m.timestamp
            per_sync[last] = []
        elif last is not None:
            per_sync[last].append(m.arbitration_id)
    for ids in list(per_sync.values())[:-1]:
        for node in range(1, 7):
            assert ids.count(0x180 + node) == 1 and ids.count(0x280 + node) == 1
            assert ids.count(0x200 + node) == 1 and ids.count(0x300 + node) == 1
    for name in PAINT6.joint_names:
        assert report["joints"][name]["tpdo_age_max_s"] == pytest.approx(DT)
    fe = [report["joints"][n]["following_error_max_rad"] for n in PAINT6.joint_names]
    assert 0 < fe[0] < 0.01 and max(fe[1:]) < 1e-6  # only joint_1 moves in the sweep
    final = arm.master.axes
    assert all(a.state is State.SWITCH_ON_DISABLED for a in final)


def _assert_safe_stop(cb, arm, s, tmp_path, reason, confirmable=True):
    assert not s.completed
    assert reason in s.stop_reason, s.stop_reason
    assert cb.valve.read().commanded_open is False
    for _ in range(15):  # the fake valve needs its close delay to report closed
        cb.cycle(cb.simulated_time_s or 0.0, DT)
    assert cb.valve.read().open is False
    for drive in arm.drives.drives.values():  # really halted and torque off, drive side
        assert drive.state not in POWERED, (drive.id, drive.state)
        assert abs(drive.demand_velocity) < 1e-6
    ev = events(tmp_path)
    steps = [e.get("step") for e in ev if e["event"] == "safe_stop"]
    assert steps[0] == "valve closed"
    if confirmable:
        assert "drives disabled" in steps and s.final_arm_enabled is False
    else:  # the master cannot see that drive any more: disabled, but not confirmed
        assert any("drive disable failed" in e.get("reason", "") for e in ev)


FAULTS = {
    "drive_fault": (
        {"kind": "drive_fault", "joint": "joint_3", "emcy_code": 0x7121},
        "joint_3 (node 3): EMCY 0x7121 motor blocked",
        True,
    ),
    "heartbeat_stop": (
        {"kind": "heartbeat_stop", "joint": "joint_2"},
        "joint_2 (node 2): no heartbeat for",
        True,
    ),
    "node_silent": (
        {"kind": "node_silent", "joint": "joint_4"},
        "joint_4 (node 4): no TPDO for 2 SYNCs",
        False,
    ),
    "tpdo_drop": (
        {"kind": "tpdo_drop", "joint": "joint_5"},
        "joint_5 (node 5): no TPDO for 2 SYNCs",
        False,
    ),
    "tpdo_late": (
        {"kind": "tpdo_late", "joint": "joint_6", "delay_cycles": 3},
        "joint_6 (node 6): no TPDO for 2 SYNCs",
        True,
    ),
    "reboot": ({"kind": "reboot", "joint": "joint_1"}, "joint_1 (node 1): drive rebooted", True),
    "bus_write_error": (
        {"kind": "bus_write_error", "duration_s": 0.05},
        "CAN bus write failed: injected",
        True,
    ),
}


@pytest.mark.parametrize("name", FAULTS)
def test_fault_mid_stroke_ends_in_a_safe_stop(tmp_path, closing, name):
    spec, reason, confirmable = FAULTS[name]
    cb, arm = ready(tmp_path, simulate={"faults": [{**spec, "at_s": 1.0}]})
    closing(cb)
    s = Executor(cb, sweep(), log_dir=tmp_path).run()
    _assert_safe_stop(cb, arm, s, tmp_path, reason, confirmable)
    assert s.duration_s == pytest.approx(1.0, abs=0.2)  # mid-stroke, found within cycles


def test_bus_write_error_for_good_the_drives_stop_on_their_sync_watchdog(tmp_path, closing):
    cb, arm = ready(tmp_path, simulate={"faults": [{"kind": "bus_write_error", "at_s": 1.0}]})
    closing(cb)
    s = Executor(cb, sweep(), log_dir=tmp_path).run()
    assert "CAN bus write failed" in s.stop_reason
    assert s.final_arm_enabled  # the master cannot confirm the drives off any more
    for _ in range(50):  # 0.2 s later (simulated): the drives' watchdog (100 ms) has acted
        cb.cycle(cb.simulated_time_s, DT)
    for drive in arm.drives.drives.values():
        assert drive.state is State.FAULT and drive.error_code == 0x8130
    assert cb.valve.read().commanded_open is False


def test_ctrl_c_mid_stroke_is_a_safe_stop(tmp_path, closing):
    cb, arm = ready(tmp_path)
    closing(cb)
    step, calls = cb.cycle, {"n": 0}

    def cycle(t, period):
        calls["n"] += 1
        if calls["n"] == 250:
            os.kill(os.getpid(), signal.SIGINT)
        return step(t, period)

    cb.cycle = cycle
    s = Executor(cb, sweep(), log_dir=tmp_path).run()
    _assert_safe_stop(cb, arm, s, tmp_path, "interrupted (SIGINT)")
    seq = [e for _, e in arm.drives.drives[1].events if e[:2].rstrip(":").isdigit()]
    assert [x.split(":")[0] for x in seq][-2:] == ["11", "12"]  # quick stop, then off


REFUSALS = {
    "missing": ({"simulate": {"missing": ["joint_3"]}}, r"joint_3 \(node 3\): no boot-up"),
    "identity": (
        {"joints": joints(joint_2={"vendor_id": 0x1234})},
        r"joint_2 \(node 2\): identity 0x1018 is vendor 0x00535053 .* expects vendor 0x00001234",
    ),
    "sdo": (
        {"simulate": {"refuse": [{"joint": "joint_4", "index": 0x6065}]}},
        r"joint_4 \(node 4\): SDO write 0x6065:00 = \d+ refused: abort 0x06090030",
    ),
    "mapping": (
        {
            "simulate": {
                "refuse": [
                    {"joint": "joint_5", "index": 0x1A01, "subindex": 1, "abort": 0x06040041}
                ]
            }
        },
        r"joint_5 \(node 5\): TPDO2 mapping refused: abort 0x06040041",
    ),  # fmt: skip
    "bus_load": (
        {"bus": {"interface": "virtual", "channel": "load", "bitrate": 250_000}},
        r"CAN bus load \d+% .* exceeds bus_load_max 70%",
    ),
}


@pytest.mark.parametrize("name", REFUSALS)
def test_refused_at_configure_in_one_line(tmp_path, closing, name):
    kw, pattern = REFUSALS[name]
    simulate = kw.pop("simulate", {}) if "simulate" in kw else {}
    cb, arm = cell(tmp_path, simulate=simulate, boot_timeout_s=0.3, **kw)
    closing(cb)
    r = cb.configure()
    assert not r and "\n" not in r.error
    import re

    assert re.search(pattern, r.error), r.error
    for drive in arm.drives.drives.values() if arm.drives else ():
        assert drive.state not in POWERED and drive.nmt_state != 5


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"joints": joints(joint_2={"node_id": 1})}, "joint_1 and joint_2 both use node id 1"),
        ({"joints": joints(joint_3={"gear_ratio": 0})}, "greater than 0"),
        ({"joints": joints(joint_3={"counts_per_rev": -5})}, "greater than 0"),
    ],
)
def test_bad_joint_tables_are_refused_by_the_options(options, message):
    with pytest.raises(Exception, match=message):
        CanOpen402Options.model_validate(can_options(**options))


def test_joints_must_match_the_robot():
    ctx = DriverContext(robot=PAINT6, control_period_s=DT)
    table = joints()
    table["joint_7"] = {**table["joint_6"], "node_id": 7}
    with pytest.raises(ConfigError, match="joint_7 not a joint of robot paint6"):
        CanOpen402Backend.create(CanOpen402Options.model_validate(can_options(joints=table)), ctx)
    del table["joint_7"], table["joint_4"]
    with pytest.raises(ConfigError, match="no drive for joint_4"):
        CanOpen402Backend.create(CanOpen402Options.model_validate(can_options(joints=table)), ctx)


# ---------------------------------------------------------------- spraystack run
def _plate_cell(tmp_path, extra_arm: str = "") -> Path:
    text = (ROOT / "sim_configs" / "plate.yaml").read_text()
    table = "\n".join(
        f"      {n}: {{node_id: {k}, counts_per_rev: 1048576, gear_ratio: 100, "
        "vendor_id: 0x00535053}"
        for k, n in enumerate(PAINT6.joint_names, start=1)
    )
    hardware = (
        "hardware:\n  arm:\n    driver: canopen-402\n"
        f"    bus: {{interface: virtual, channel: cli{os.getpid()}}}\n"
        f"    joints:\n{table}\n{extra_arm}"
        "  valve: &fake {driver: fake}\n  io: *fake\n"
    )
    lines = [hardware if ln.startswith("sim:") else ln + "\n" for ln in text.splitlines()]
    cfg = tmp_path / "cell.yaml"
    cfg.write_text("".join(lines))
    return cfg


def test_spraystack_run_with_a_drive_fault_names_it_in_run_json(tmp_path, cli, planned_plate):
    extra = (
        "    simulate:\n      motion: follower\n"
        "      faults: [{kind: drive_fault, joint: joint_2, emcy_code: 0x3210, at_s: 1.5}]\n"
    )
    out = tmp_path / "run"
    trajectory = str(planned_plate / "trajectory.npz")
    res = cli("run", str(_plate_cell(tmp_path, extra)), "--out", str(out), "--trajectory",
              trajectory, "--no-replay", "--json")  # fmt: skip
    report = json.loads((out / "run.json").read_text())
    assert not report["completed"]
    assert "joint_2 (node 2): EMCY 0x3210 DC link over-voltage" in report["stop_reason"]
    can_report = report["drivers"]["canopen-402"]
    assert can_report["bus_trace"] == "bus_trace.log" and (out / "bus_trace.log").exists()
    assert set(can_report["joints"]) == set(PAINT6.joint_names)
    assert "tpdo_age_max_s" in can_report["joints"]["joint_1"]
    assert res.returncode == 1, res.stderr  # a safe stop, not a refusal


def test_spraystack_run_refuses_a_wrong_identity_as_not_ready(tmp_path, cli, planned_plate):
    extra = "    simulate: {motion: follower, identity: {joint_6: [0x99, 0x402]}}\n"
    res = cli("run", str(_plate_cell(tmp_path, extra)), "--out", str(tmp_path / "run"),
              "--trajectory", str(planned_plate / "trajectory.npz"), "--no-replay")  # fmt: skip
    assert res.returncode == 3, res.stderr  # Exit.NOT_READY: the device is not the one configured
    lines = res.stderr.strip().splitlines()
    assert "joint_6 (node 6): identity 0x1018 is vendor 0x00000099" in lines[-1]
    assert not (tmp_path / "run" / "execution_log.csv").exists()  # nothing moved


def _cycle_until(cb, predicate, n=50):
    for k in range(n):
        t = (k + 1) * DT
        state = cb.arm.read(t, DT)
        if predicate(state):
            return state
        cb.arm.write(t, DT, state.positions)
        cb.cycle(t, DT)
    raise AssertionError(f"not reached: {cb.arm.read().fault}")


def test_deactivate_quick_stops_drives_left_enabled(tmp_path, closing):
    cb, arm = ready(tmp_path)
    closing(cb)
    assert cb.arm.enable()
    _cycle_until(cb, lambda s: s.enabled)
    assert all(d.state is State.OPERATION_ENABLED for d in arm.drives.drives.values())
    assert cb.deactivate()
    assert all(d.state is State.SWITCH_ON_DISABLED for d in arm.drives.drives.values())


def test_reset_clears_a_drive_fault_and_enables_again(tmp_path, closing):
    spec = {"kind": "drive_fault", "joint": "joint_2", "emcy_code": 0x4310, "at_s": 0.05}
    cb, arm = ready(tmp_path, simulate={"faults": [spec]})
    closing(cb)
    assert cb.arm.enable()
    state = _cycle_until(cb, lambda s: s.fault)
    assert "joint_2 (node 2): EMCY 0x4310 drive over-temperature" in state.fault
    assert not cb.arm.enable()  # a latched fault: reset first
    assert cb.deactivate() and cb.reset() and cb.activate()
    assert arm.drives.drives[2].state is State.SWITCHED_ON  # 402 fault reset (15) + 2, 3
    assert cb.arm.enable()
    assert _cycle_until(cb, lambda s: s.enabled).fault is None
