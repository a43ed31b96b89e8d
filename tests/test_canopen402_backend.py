"""canopen-402 behind the HAL: the executor streams a sweep to simulated CiA 402 drives
(drivers.sim_cia402, hosted by stack.hal.simulated.SimulationHost in lock-step) on the
in-process virtual bus (valve and cell I/O on the fake driver); every injected fault and
Ctrl-C mid-stroke ends in the executor's safe stop with the valve closed and the drives
halted then disabled; every start-up refusal is one line before anything moves; every ending
of a program leaves the drives SWITCH ON DISABLED and NMT pre-operational (or stopped), as the
drives themselves recorded it; the ``spraystack run`` path writes the bus trace and the
per-joint figures into run.json."""

from __future__ import annotations

import contextlib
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
from drivers.canopen402.statemachine import State
from drivers.sim_cia402.cia402 import TORQUE_ON, PowerState
from drivers.sim_cia402.options import SimCia402Options
from stack.errors import ConfigError
from stack.hal.builder import CellNotReady, active_cell
from stack.hal.executor import Executor, PreflightError
from stack.hal.fake import FakeBackend, FakeOptions
from stack.hal.interfaces import CellBackend, DriverContext
from stack.hal.registry import driver_class
from stack.hal.simulated import SimulationHost
from stack.motion.robot import builtin_robot_yaml, load_robot_description
from stack.motion.trajectory import TrajectoryFile
from stack.scenario import load_scenario
from stack.scenario.hardware import device_model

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


def can_options(**kw) -> dict:
    return {
        "bus": {"interface": "virtual", "channel": f"hal{next(_channels)}", "bitrate": 1_000_000},
        "joints": joints(),
        **kw,
    }


class Cell:
    """The arm on canopen-402, valve and I/O on the fake driver, and the simulated drives on
    the arm's bus, hosted as ``spraystack run`` hosts them (lock-step: stepped after every
    cycle of the cell)."""

    def __init__(self, tmp_path, simulate=None, **kw):
        traj = sweep()
        ctx = DriverContext(
            robot=PAINT6, control_period_s=DT, initial_q=traj.q[0], log_dir=tmp_path
        )
        options = device_model("canopen-402").model_validate(can_options(**kw))
        self.arm = CanOpen402Backend.create(options, ctx)
        fake = FakeBackend.create(FakeOptions(), ctx)
        self.cb = CellBackend({"arm": self.arm, "valve": fake, "io": fake})
        settings = SimCia402Options.model_validate({"motion": "follower", **(simulate or {})})
        self.host = SimulationHost({"arm": settings}, {"arm": options}, ctx)
        self.host.start(self.cb)
        self.drives = self.host.device("arm")

    def close(self):
        try:
            self.cb.close()
        finally:
            self.host.close()


def cell(tmp_path, **kw) -> tuple[CellBackend, CanOpen402Backend, Cell]:
    c = Cell(tmp_path, **kw)
    return c.cb, c.arm, c


def ready(tmp_path, **kw):
    cb, arm, c = cell(tmp_path, **kw)
    r = cb.configure()
    assert r, r.error
    r = cb.activate()
    assert r, r.error
    return cb, arm, c


def events(log_dir: Path) -> list[dict]:
    return [json.loads(x) for x in (log_dir / "events.jsonl").read_text().splitlines()]


@pytest.fixture
def closing():
    cells = []
    yield cells.append
    for c in cells:
        c.close()


def sim_drives(c: Cell):
    return c.drives.drives.values()


def test_registered_by_entry_point():
    assert driver_class("canopen-402") is CanOpen402Backend


def test_executor_completes_a_sweep_and_the_trace_has_one_sync_per_cycle(tmp_path, closing):
    cb, arm, c = ready(tmp_path, simulate={"lag_s": 0.004})
    closing(c)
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


def _assert_safe_stop(cb, c, s, tmp_path, reason, confirmable=True):
    assert not s.completed
    assert reason in s.stop_reason, s.stop_reason
    assert cb.valve.read().commanded_open is False
    for _ in range(15):  # the fake valve needs its close delay to report closed
        cb.cycle(cb.simulated_time_s or 0.0, DT)
    assert cb.valve.read().open is False
    for drive in sim_drives(c):  # really halted and torque off, drive side
        assert drive.state not in TORQUE_ON, (drive.id, drive.state)
        assert abs(drive.demand_velocity) < 1e-6
    ev = events(tmp_path)
    steps = [e.get("step") for e in ev if e["event"] == "safe_stop"]
    assert steps[0] == "valve close sent"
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
    "heartbeat_loss": (
        {"kind": "heartbeat_loss", "joint": "joint_2"},
        "joint_2 (node 2): no heartbeat for",
        True,
    ),
    "drive_silent": (
        {"kind": "drive_silent", "joint": "joint_4"},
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
    "drive_reboot": (
        {"kind": "drive_reboot", "joint": "joint_1"},
        "joint_1 (node 1): drive rebooted",
        True,
    ),
    "bus_write_error": (
        {"kind": "bus_write_error", "duration_s": 0.05},
        "CAN bus write failed",
        True,
    ),
}


@pytest.mark.parametrize("name", FAULTS)
def test_fault_mid_stroke_ends_in_a_safe_stop(tmp_path, closing, name):
    spec, reason, confirmable = FAULTS[name]
    cb, arm, c = ready(tmp_path, simulate={"faults": [{**spec, "at_s": 1.0}]})
    closing(c)
    s = Executor(cb, sweep(), log_dir=tmp_path).run()
    _assert_safe_stop(cb, c, s, tmp_path, reason, confirmable)
    assert s.duration_s == pytest.approx(1.0, abs=0.2)  # mid-stroke, found within cycles


def test_bus_write_error_for_good_the_drives_stop_on_their_sync_watchdog(tmp_path, closing):
    cb, arm, c = ready(tmp_path, simulate={"faults": [{"kind": "bus_write_error", "at_s": 1.0}]})
    closing(c)
    s = Executor(cb, sweep(), log_dir=tmp_path).run()
    assert "CAN bus write failed" in s.stop_reason
    assert s.final_arm_enabled  # the master cannot confirm the drives off any more
    for _ in range(50):  # 0.2 s later (simulated): the drives' watchdog (100 ms) has acted
        cb.cycle(cb.simulated_time_s, DT)
    for drive in sim_drives(c):
        assert drive.state is PowerState.FAULT and drive.error_code == 0x8130
    assert cb.valve.read().commanded_open is False


def test_ctrl_c_mid_stroke_is_a_safe_stop(tmp_path, closing):
    cb, arm, c = ready(tmp_path)
    closing(c)
    step, calls = cb.cycle, {"n": 0}

    def cycle(t, period):
        calls["n"] += 1
        if calls["n"] == 250:
            os.kill(os.getpid(), signal.SIGINT)
        return step(t, period)

    cb.cycle = cycle
    s = Executor(cb, sweep(), log_dir=tmp_path).run()
    _assert_safe_stop(cb, c, s, tmp_path, "interrupted (SIGINT)")
    numbers = [n for _, n, _ in c.drives.drives[1].transitions]
    assert numbers[-2:] == [11, 12]  # quick stop, then off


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
    kw = dict(kw)
    simulate = kw.pop("simulate", {})
    cb, arm, c = cell(tmp_path, simulate=simulate, boot_timeout_s=0.3, **kw)
    closing(c)
    r = cb.configure()
    assert not r and "\n" not in r.error
    import re

    assert re.search(pattern, r.error), r.error
    for drive in sim_drives(c):
        assert drive.state not in TORQUE_ON and drive.nmt_state != 0x05  # not operational


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"joints": joints(joint_2={"node_id": 1})}, "joint_1 and joint_2 both use node id 1"),
        ({"joints": joints(joint_3={"gear_ratio": 0})}, "greater than 0"),
        ({"joints": joints(joint_3={"counts_per_rev": -5})}, "greater than 0"),
        ({"simulate": {"motion": "plant"}}, "in the cell's simulated: section"),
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
def _plate_cell(tmp_path, simulated: str = "{motion: follower}", extra_arm: str = "") -> Path:
    """plate.yaml with its arm on canopen-402 (valve and I/O fake) and ``simulated.arm:``
    ``simulated`` (the drives' own settings, a YAML flow mapping)."""
    text = (ROOT / "sim_configs" / "plate.yaml").read_text()
    table = "\n".join(
        f"      {n}: {{node_id: {k}, counts_per_rev: 1048576, gear_ratio: 100, "
        "vendor_id: 0x00535053}"
        for k, n in enumerate(PAINT6.joint_names, start=1)
    )
    hardware = (
        "hardware:\n  arm:\n    driver: canopen-402\n"
        f"    bus: {{interface: virtual, channel: cli{next(_channels)}x{os.getpid()}}}\n"
        f"    joints:\n{table}\n{extra_arm}"
        "  valve: &fake {driver: fake}\n  io: *fake\n"
        f"simulated:\n  arm: {simulated}\n"
    )
    lines = [hardware if ln.startswith("sim:") else ln + "\n" for ln in text.splitlines()]
    cfg = tmp_path / "cell.yaml"
    cfg.write_text("".join(lines))
    return cfg


def test_spraystack_run_with_a_drive_fault_names_it_in_run_json(tmp_path, cli, planned_plate):
    simulated = (
        "{motion: follower, faults: [{kind: drive_fault, joint: joint_2, emcy_code: 0x3210, "
        "at_s: 1.5}]}"
    )
    out = tmp_path / "run"
    trajectory = str(planned_plate / "trajectory.npz")
    res = cli("run", str(_plate_cell(tmp_path, simulated)), "--out", str(out), "--trajectory",
              trajectory, "--no-replay", "--json")  # fmt: skip
    report = json.loads((out / "run.json").read_text())
    assert not report["completed"]
    assert "joint_2 (node 2): EMCY 0x3210 DC link over-voltage" in report["stop_reason"]
    can_report = report["drivers"]["canopen-402"]
    assert can_report["bus_trace"] == "bus_trace.log" and (out / "bus_trace.log").exists()
    assert set(can_report["joints"]) == set(PAINT6.joint_names)
    assert "tpdo_age_max_s" in can_report["joints"]["joint_1"]
    assert report["simulated"]["arm"]["faults"][0]["kind"] == "drive_fault"
    assert res.returncode == 1, res.stderr  # a safe stop, not a refusal


def test_spraystack_run_refuses_a_wrong_identity_as_not_ready(tmp_path, cli, planned_plate):
    simulated = "{motion: follower, identity: {joint_6: [0x99, 0x402]}}"
    res = cli("run", str(_plate_cell(tmp_path, simulated)), "--out", str(tmp_path / "run"),
              "--trajectory", str(planned_plate / "trajectory.npz"), "--no-replay")  # fmt: skip
    assert res.returncode == 3, res.stderr  # Exit.NOT_READY: the device is not the one configured
    lines = res.stderr.strip().splitlines()
    assert "joint_6 (node 6): identity 0x1018 is vendor 0x00000099" in lines[-1]
    assert not (tmp_path / "run" / "execution_log.csv").exists()  # nothing moved


def test_simulated_settings_are_checked_against_the_drives_table(tmp_path, cli):
    res = cli("run", str(_plate_cell(tmp_path, "{motion: follower, missing: [joint_9]}")),
              "--out", str(tmp_path / "run"))  # fmt: skip
    assert res.returncode == 2
    assert "simulated.arm: names joints without a drive: joint_9" in res.stderr
    res = cli("run", str(_plate_cell(tmp_path, "{motion: folower}")), "--out",
              str(tmp_path / "run"))  # fmt: skip
    assert res.returncode == 2 and "simulated.arm.motion" in res.stderr, res.stderr


# ---------------------------------------------------------------- every ending (issue 19.6)
def _ended(host: SimulationHost, nmt=0x80, nmt_state=0x7F, faulted=()) -> None:
    """What the drives themselves say of the end: every node sent NMT ``nmt`` last (0x80
    enter pre-operational, 0x02 stop) and standing there, SWITCH ON DISABLED, torque off; a
    drive in ``faulted`` stays in FAULT (latched until the operator's reset, torque off)."""
    drives = host.device("arm")
    received = drives.received()
    for node, drive in drives.drives.items():
        last = [e["command"] for e in received if e["kind"] == "nmt" and e["node"] in (node, 0)]
        assert last and last[-1] == nmt, (node, last)
        assert drive.nmt_state == nmt_state, (node, drive.nmt_state)
        expected = PowerState.FAULT if node in faulted else PowerState.SWITCH_ON_DISABLED
        assert drive.state is expected, (node, drive.state)


def _run_ending(tmp_path, ending: str, end_nmt_state: str = "pre-operational"):
    extra = f"    end_nmt_state: {end_nmt_state}\n"
    simulated = "{motion: follower}"
    if ending == "safe stop":
        simulated = "{motion: follower, faults: [{kind: drive_fault, joint: joint_3, at_s: 1.0}]}"
    cfg = load_scenario(_plate_cell(tmp_path, simulated, extra))
    devices = cfg.devices()
    traj = sweep()
    if ending == "preflight refusal":  # a start 0.2 rad away and no approach allowed
        traj.q[:, 0] += 0.2
    ctx = DriverContext(robot=PAINT6, control_period_s=DT, initial_q=sweep().q[0],
                        log_dir=tmp_path)  # fmt: skip
    host = SimulationHost(cfg.simulated_settings(), devices, ctx)
    raised = {"ctrl-c": KeyboardInterrupt, "exception": RuntimeError,
              "preflight refusal": PreflightError}.get(ending)  # fmt: skip
    with pytest.raises(raised) if raised else contextlib.nullcontext():
        with active_cell(devices, ctx, host=host) as cb:
            if ending == "exception":
                raise RuntimeError("a bug in the job")
            if ending == "ctrl-c":  # between cycles, outside the executor's own handler
                cb.arm.enable()
                _cycle_until(cb, lambda s: s.enabled)
                raise KeyboardInterrupt
            s = Executor(cb, traj, log_dir=tmp_path).run()
            assert s.completed is (ending == "normal end"), s.stop_reason
    return host


@pytest.mark.parametrize(
    "ending", ["normal end", "safe stop", "preflight refusal", "ctrl-c", "exception"]
)
def test_every_ending_leaves_the_drives_disabled_and_pre_operational(tmp_path, ending):
    host = _run_ending(tmp_path, ending)
    _ended(host, faulted=(3,) if ending == "safe stop" else ())
    if ending == "normal end":  # the program really ran: operational, enabled, then back
        words = [e["value"] for e in host.device("arm").received() if e["kind"] == "controlword"]
        assert 0x0F in words


def test_end_nmt_state_stopped(tmp_path):
    _ended(_run_ending(tmp_path, "normal end", "stopped"), nmt=0x02, nmt_state=0x04)


def test_refused_at_configure_the_drives_stay_pre_operational(tmp_path):
    cfg = load_scenario(_plate_cell(tmp_path, "{motion: follower, identity: {joint_2: [1, 2]}}"))
    ctx = DriverContext(robot=PAINT6, control_period_s=DT, log_dir=tmp_path)
    host = SimulationHost(cfg.simulated_settings(), cfg.devices(), ctx)
    with pytest.raises(CellNotReady, match="joint_2 \\(node 2\\): identity"):
        with active_cell(cfg.devices(), ctx, host=host):
            pass
    received = host.device("arm").received()
    assert not [e for e in received if e["kind"] == "nmt" and e["command"] == 0x01]  # no start
    for drive in host.device("arm").drives.values():
        assert drive.nmt_state == 0x7F and drive.state not in TORQUE_ON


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
    cb, arm, c = ready(tmp_path)
    closing(c)
    assert cb.arm.enable()
    _cycle_until(cb, lambda s: s.enabled)
    assert all(d.state is PowerState.OPERATION_ENABLED for d in sim_drives(c))
    c.host.run_free()  # as the builder: the end of a program is not cycled
    assert cb.deactivate()
    assert all(d.state is PowerState.SWITCH_ON_DISABLED for d in sim_drives(c))


def test_reset_clears_a_drive_fault_and_enables_again(tmp_path, closing):
    spec = {"kind": "drive_fault", "joint": "joint_2", "emcy_code": 0x4310, "at_s": 0.05}
    cb, arm, c = ready(tmp_path, simulate={"faults": [spec]})
    closing(c)
    assert cb.arm.enable()
    state = _cycle_until(cb, lambda s: s.fault)
    assert "joint_2 (node 2): EMCY 0x4310 drive over-temperature" in state.fault
    assert not cb.arm.enable()  # a latched fault: reset first
    c.host.run_free()
    assert cb.deactivate() and cb.reset() and cb.activate()
    assert c.drives.drives[2].state is PowerState.SWITCHED_ON  # 402 fault reset (15) + 2, 3
    assert cb.arm.enable()
    assert _cycle_until(cb, lambda s: s.enabled).fault is None
