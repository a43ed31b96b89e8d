"""HAL: guarded lifecycle, requests, composed cells, the driver registry, and the executor
on the pure-Python ``fake`` driver (no Drake: these run in milliseconds)."""

from __future__ import annotations

import json
from importlib.metadata import entry_points

import numpy as np
import pytest

from stack.errors import ConfigError
from stack.hal.executor import Executor, ExecutorOptions, PreflightError
from stack.hal.fake import FakeBackend, FakeOptions
from stack.hal.interfaces import (
    OK,
    CellBackend,
    DriverContext,
    Lifecycle,
    Result,
    SimulatedCell,
    ValveInterface,
    ValveState,
)
from stack.hal.registry import GROUP, build_cell, driver_class, registered_drivers
from stack.motion.robot import builtin_robot_yaml, load_robot_description
from stack.motion.trajectory import TrajectoryFile, ValveDelays

PAINT6 = load_robot_description(builtin_robot_yaml("paint6"))
FAKE = {"driver": "fake"}
DT = 0.004


def sweep(duration_s=2.0, valve_s=(0.6, 1.4)) -> TrajectoryFile:
    t = np.arange(int(round(duration_s / DT)) + 1) * DT
    q = np.tile(PAINT6.home, (len(t), 1))
    qd = np.zeros_like(q)
    q[:, 0] += 0.2 * 0.5 * (1 - np.cos(np.pi * t / duration_s))
    qd[:, 0] = 0.2 * 0.5 * np.pi / duration_s * np.sin(np.pi * t / duration_s)
    valve = (t >= valve_s[0] - 1e-9) & (t < valve_s[1] - 1e-9)
    return TrajectoryFile(PAINT6.robot_id, PAINT6.joint_names, DT, t, q, qd, valve)


def fake(**options) -> FakeBackend:
    be = FakeBackend(PAINT6, FakeOptions(**options))
    assert be.configure().ok and be.activate().ok
    return be


# ----------------------------------------------------------------------------- lifecycle
def test_transitions_are_guarded_and_run_by_the_base_class():
    be = FakeBackend(PAINT6)
    assert be.state is Lifecycle.UNCONFIGURED
    r = be.activate()
    assert not r and "cannot activate from unconfigured" in r.error
    assert be.configure().ok and be.state is Lifecycle.INACTIVE
    assert not be.configure().ok  # only from UNCONFIGURED
    assert be.arm.state is Lifecycle.INACTIVE and be.valve.state is Lifecycle.INACTIVE
    assert be.activate().ok and be.state is Lifecycle.ACTIVE
    assert be.arm.state is Lifecycle.ACTIVE
    assert be.deactivate().ok and be.state is Lifecycle.INACTIVE
    assert not be.deactivate().ok  # only from ACTIVE
    assert be.cleanup().ok and be.state is Lifecycle.UNCONFIGURED
    be.close()
    be.close()  # idempotent
    assert be.state is Lifecycle.FINALIZED and not be.configure().ok


def test_a_failing_hook_sends_the_component_to_fault_through_its_fail_safe():
    class Flaky(FakeBackend):
        def _activate_device(self):
            raise OSError("bus off")

    be = Flaky(PAINT6)
    assert be.configure().ok
    be.valve.model.commanded = be.valve.model.flowing = True  # as if it had been left open
    r = be.activate()
    assert not r and r.error == "fake: activate failed: bus off"
    assert be.state is Lifecycle.FAULT and be.valve.state is Lifecycle.FAULT
    assert not be.valve.read().open and not be.valve.read().commanded_open  # fail-safe ran
    assert be.reset().ok and be.state is Lifecycle.INACTIVE
    assert be.valve.state is Lifecycle.INACTIVE


def test_backend_is_a_context_manager():
    with FakeBackend(PAINT6) as be:
        assert be.configure().ok
    assert be.state is Lifecycle.FINALIZED


def test_enable_is_a_request_the_drive_confirms_cycles_later():
    be = fake(enable_cycles=3)
    assert be.arm.enable().ok and not be.arm.read().enabled
    for _ in range(2):
        assert be.cycle(0.0, DT).ok and not be.arm.read().enabled
    assert be.cycle(0.0, DT).ok and be.arm.read().enabled
    assert be.arm.disable().ok and be.arm.read().enabled  # disable rides on SYNCs too
    be.cycle(0.0, DT)
    be.cycle(0.0, DT)
    assert not be.arm.read().enabled


# ----------------------------------------------------------------------------- executor
def test_executor_on_the_fake_cell_cycles_until_enabled_and_completes(tmp_path):
    be = fake(enable_cycles=5)
    traj = sweep()
    s = Executor(be, traj, log_dir=tmp_path).run()
    assert s.completed and s.stop_reason is None
    assert s.cycles == len(traj.time_s)
    # 5 cycles to enable, the program, 2 to disable (the request rides on a SYNC)
    assert be.cycles == 5 + len(traj.time_s) + 2
    assert not be.arm.read().enabled and not be.valve.read().open
    np.testing.assert_allclose(be.arm.read().positions, traj.q[-1])
    assert s.valve_commanded_open_s == pytest.approx(s.valve_planned_open_s, abs=DT)


def test_drives_that_never_confirm_enable_are_refused_before_anything_moves(tmp_path):
    be = fake(enable_cycles=1000)
    opt = ExecutorOptions(enable_timeout_s=0.1)
    with pytest.raises(PreflightError, match=r"cannot enable the arm: not enabled after 0.1 s"):
        Executor(be, sweep(), opt, log_dir=tmp_path).run()
    np.testing.assert_allclose(be.arm.read().positions, PAINT6.home)
    events = [json.loads(x) for x in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert events[-1]["event"] == "refused"


@pytest.mark.parametrize(
    ("kind", "reason"),
    [
        ("estop", "E-stop pressed"),
        ("door", "booth door open"),
        ("drive", "arm fault: servo overload"),
        ("cycle_error", "backend cycle failed: fake: bus off"),
    ],
)
def test_faults_mid_stroke_end_in_a_safe_stop(tmp_path, kind, reason):
    text = {"drive": "servo overload", "cycle_error": "bus off"}.get(kind, "injected")
    be = fake(faults=[{"kind": kind, "at_s": 1.0, "text": text}])
    s = Executor(be, sweep(), log_dir=tmp_path).run()
    assert not s.completed and reason in s.stop_reason
    assert s.duration_s == pytest.approx(1.0, abs=5 * DT)  # fake time counts the enable too
    assert not be.valve.read().commanded_open and not be.valve.read().open
    assert not be.arm.read().enabled
    steps = [
        json.loads(x).get("step")
        for x in (tmp_path / "events.jsonl").read_text().splitlines()
        if json.loads(x)["event"] == "safe_stop"
    ]
    assert steps[0] == "valve close sent"


def test_valve_that_never_opens_is_caught(tmp_path):
    be = fake(faults=[{"kind": "valve_stuck_closed", "at_s": 0.0}])
    s = Executor(be, sweep(), log_dir=tmp_path).run()
    assert "valve commanded open but not reported open" in s.stop_reason


# ----------------------------------------------------------------------------- cells
class CountingValve(ValveInterface):
    def __init__(self):
        self.open_ = False

    def read(self, t=None, period=None):
        return ValveState(self.open_, self.open_)

    def write(self, t, period, open_):
        self.open_ = bool(open_)
        return OK


def test_a_cell_composes_drivers_and_cycles_each_once():
    arm_side = fake()
    arm_side.deactivate()
    arm_side.cleanup()
    plc = FakeBackend(PAINT6, FakeOptions(valve_open_delay_s=0.0, valve_close_delay_s=0.0))
    cell = CellBackend({"arm": arm_side, "valve": plc, "io": plc})
    assert cell.drivers == [plc, arm_side]  # the valve's driver comes up first
    assert cell.name == "fake"  # driver names, each once
    assert cell.configure().ok and cell.activate().ok
    assert arm_side.state is plc.state is Lifecycle.ACTIVE
    assert cell.cycle(0.0, DT).ok
    assert arm_side.cycles == plc.cycles == 1
    assert cell.valve is plc.valve and cell.arm is arm_side.arm
    assert cell.capability(SimulatedCell) is None
    cell.error("E-stop chain")  # the fail-safe reaches every driver
    assert plc.state is Lifecycle.FAULT and arm_side.state is Lifecycle.FAULT
    cell.close()
    assert arm_side.state is plc.state is Lifecycle.FINALIZED


def test_a_cell_needs_every_role_from_a_driver_that_provides_it():
    be = FakeBackend(PAINT6)
    with pytest.raises(ValueError, match="needs a driver for io"):
        CellBackend({"arm": be, "valve": be})

    class ArmOnly(FakeBackend):
        provides = frozenset({"arm"})

    arm = ArmOnly(PAINT6)
    with pytest.raises(ValueError, match="does not provide the valve"):
        CellBackend({"arm": arm, "valve": arm, "io": be})


# ----------------------------------------------------------------------------- registry
def test_fake_is_registered_by_entry_point_like_any_driver():
    names = {ep.name: ep.value for ep in entry_points(group=GROUP)}
    assert names["fake"] == "stack.hal.fake:FakeBackend"
    assert registered_drivers()["fake"] == "stack.hal.fake:FakeBackend"
    assert driver_class("fake") is FakeBackend


def test_unknown_and_broken_drivers_are_one_line_errors():
    with pytest.raises(ConfigError, match=r"hardware.arm.driver: unknown driver 'nope'"):
        driver_class("nope", "hardware.arm.driver")


def test_hardware_section_builds_one_instance_per_distinct_driver():
    from stack.scenario import parse_scenario

    plc = {"driver": "fake", "enable_cycles": 0}
    cfg = parse_scenario({"hardware": {"arm": {"driver": "fake"}, "valve": plc, "io": dict(plc)}})
    devices = cfg.devices()
    assert devices["valve"] == devices["io"] and devices["arm"] != devices["valve"]
    cell = build_cell(devices, DriverContext(robot=PAINT6))
    assert len(cell.drivers) == 2 and cell.roles["valve"] is cell.roles["io"]
    assert cell.roles["valve"].opt.enable_cycles == 0
    cell.close()


@pytest.mark.parametrize(
    ("hardware", "message"),
    [
        ({"arm": {"driver": "fake"}, "valve": {"driver": "fake"}}, "hardware.io: required"),
        (
            {"arm": {"driver": "fake", "enable_cycle": 1}, "valve": FAKE, "io": FAKE},
            "hardware.arm: unknown key 'enable_cycle' — did you mean 'enable_cycles'?",
        ),
        (
            {"arm": {"driver": "fake"}, "valve": {"no": 1}, "io": {"driver": "fake"}},
            "hardware.valve.driver: required",
        ),
        (
            {"arm": {"driver": "fake"}, "valve": {"driver": "canbus"}, "io": {"driver": "fake"}},
            "hardware.valve.driver: unknown driver 'canbus'",
        ),
    ],
)
def test_bad_hardware_sections_are_refused_in_one_line(hardware, message):
    from stack.scenario import parse_scenario

    with pytest.raises(ConfigError) as exc:
        parse_scenario({"hardware": hardware}, "cell.yaml")
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_hardware_and_the_sim_shorthand_are_not_both_given():
    from stack.scenario import parse_scenario

    hw = {"arm": {"driver": "fake"}, "valve": {"driver": "fake"}, "io": {"driver": "fake"}}
    with pytest.raises(ConfigError, match="either hardware:"):
        parse_scenario({"hardware": hw, "sim": {"meshcat": False}})


def test_result_is_falsy_on_failure():
    assert OK and not Result.fail("x")


def test_spraystack_run_on_a_cell_that_names_the_fake_driver(tmp_path):
    """A new driver needs one module and one entry point: the fake one, through `run`."""
    from pathlib import Path

    from conftest import run_in_process

    root = Path(__file__).resolve().parents[1]
    text = (root / "sim_configs" / "plate.yaml").read_text()
    hardware = (
        "hardware:\n  arm: &cell {driver: fake, enable_cycles: 4}\n  valve: *cell\n  io: *cell\n"
    )
    lines = [hardware if ln.startswith("sim:") else ln + "\n" for ln in text.splitlines()]
    cfg = tmp_path / "cell.yaml"
    cfg.write_text("".join(lines))
    out = tmp_path / "run"
    res = run_in_process("run", str(cfg), "--out", str(out), "--json", cwd=root)
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    assert report["completed"] and report["backend"] == "fake"
    assert report["hardware"]["arm"]["driver"] == "fake"
    assert report["hardware"]["arm"]["enable_cycles"] == 4
    assert "simulated" not in report["thickness_um"]  # no simulator: no simulated film
    assert report["cycles"] == report["executor"]["planned_cycles"]
    assert json.loads((out / "run.json").read_text())["completed"]


def test_valve_commands_go_out_early_by_the_valve_drivers_link_latency(tmp_path):
    """A valve behind a link with a measured 8 ms latency gets every command 2 periods early."""
    from stack.hal.fake import FakeValve

    class LinkedValve(FakeValve):
        @property
        def command_lead_s(self) -> float:
            return 0.008

    be = fake()
    plain = Executor(be, sweep(), log_dir=tmp_path / "plain").run()
    be = fake()
    be.valve = LinkedValve(
        be, ValveDelays(be.valve.model.open_delay_s, be.valve.model.close_delay_s)
    )
    assert be.valve.configure().ok and be.valve.activate().ok
    early = Executor(be, sweep(), log_dir=tmp_path / "early").run()
    assert plain.completed and early.completed

    def valve_samples(d):
        return [
            json.loads(x)["sample"]
            for x in (d / "events.jsonl").read_text().splitlines()
            if json.loads(x)["event"] == "valve"
        ]

    a, b = valve_samples(tmp_path / "plain"), valve_samples(tmp_path / "early")
    assert len(a) == len(b) == 2 and [x - y for x, y in zip(a, b, strict=True)] == [2, 2]
    assert early.valve_commanded_open_s == pytest.approx(plain.valve_commanded_open_s)
