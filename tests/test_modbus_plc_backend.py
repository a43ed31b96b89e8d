"""modbus-plc on the HAL: a cell with the arm on the ``fake`` driver and the valve and cell
I/O on the simulated PLC over Modbus/TCP loopback. Every injected PLC fault mid-run ends in
a safe stop with the valve shut (by command, by the PLC's supply shut-off or by its heartbeat
watchdog, which the log says) and the arm halted and disabled.

Lock-step runs (simulated time) are deterministic on the simulated clock; the real-time run
uses wide margins (this VM has 20-45 ms hiccups)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from drivers.modbus_plc.backend import ModbusPlcBackend, ModbusPlcOptions
from stack.errors import ConfigError
from stack.hal.executor import Executor, ExecutorOptions
from stack.hal.fake import FakeBackend, FakeOptions
from stack.hal.interfaces import CellBackend, DriverContext, Lifecycle
from stack.hal.registry import driver_class
from stack.motion.robot import builtin_robot_yaml, load_robot_description
from stack.motion.trajectory import TrajectoryFile, ValveDelays

PAINT6 = load_robot_description(builtin_robot_yaml("paint6"))
DT = 0.004
OPEN_S, CLOSE_S = 0.6, 1.4  # valve commanded open over this window of the sweep
# a stale snapshot or a lost connection, whichever the worker / the deadline sees first
LINK_FAILED = "no answer from PLC|connection to the PLC lost"
GUN_OPEN, GUN_CLOSE = PAINT6.gun.valve_open_delay_s, PAINT6.gun.valve_close_delay_s


def sweep(duration_s=2.0) -> TrajectoryFile:
    t = np.arange(int(round(duration_s / DT)) + 1) * DT
    q = np.tile(PAINT6.home, (len(t), 1))
    qd = np.zeros_like(q)
    q[:, 0] += 0.2 * 0.5 * (1 - np.cos(np.pi * t / duration_s))
    qd[:, 0] = 0.2 * 0.5 * np.pi / duration_s * np.sin(np.pi * t / duration_s)
    valve = (t >= OPEN_S - 1e-9) & (t < CLOSE_S - 1e-9)
    delays = ValveDelays(GUN_OPEN, GUN_CLOSE)  # planned for the gun's delays
    return TrajectoryFile(
        PAINT6.robot_id, PAINT6.joint_names, DT, t, q, qd, valve, valve_delays=delays
    )


def cell(realtime: bool = False, **options) -> tuple[CellBackend, ModbusPlcBackend]:
    traj = sweep()
    context = DriverContext(
        robot=PAINT6, control_period_s=DT, initial_q=traj.q[0], simulated_time=not realtime
    )
    options.setdefault("simulate", True)
    # lock-step: simulated time waits for the answer; a shared host under load can take over
    # 100 ms to answer on loopback, which is no PLC fault
    options.setdefault("timeout_s", 0.1 if realtime else 1.0)
    plc = ModbusPlcBackend.create(ModbusPlcOptions(**options), context)
    arm = FakeBackend.create(FakeOptions(), context)
    be = CellBackend({"arm": arm, "valve": plc, "io": plc})
    for step in (be.configure, be.activate):
        r = step()
        assert r, r.error
    return be, plc


def run(tmp_path, realtime=False, **options):
    be, plc = cell(realtime, **options)
    # 200 ms: a loaded shared host; the valve windows follow the trajectory's delays
    opt = ExecutorOptions(watchdog_periods=50 if realtime else 2.0)
    try:
        summary = Executor(be, sweep(), opt, log_dir=tmp_path, realtime=realtime).run()
        events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
        report = be.run_report()["modbus-plc"]
        arm_enabled = be.arm.read().enabled
    finally:
        be.close()
    return summary, events, report, plc, arm_enabled


def fault(kind: str, at_s: float = 1.0, **params) -> dict:
    """A simulated-PLC fault ``at_s`` after activation (the run starts there)."""
    return {"plc": {"faults": [{"kind": kind, "at_s": at_s, **params}]}}


def stopped_safely(summary, events, plc, arm_enabled) -> None:
    assert not summary.completed and summary.stop_reason
    assert not plc.plc.valve_flowing(), "paint still flows at the PLC"
    assert not arm_enabled and not summary.final_arm_enabled
    steps = [e.get("step") for e in events if e["event"] == "safe_stop"]
    assert "motion halted" in steps and "drives disabled" in steps


def test_entry_point_and_options_are_registered():
    assert driver_class("modbus-plc") is ModbusPlcBackend
    assert ModbusPlcBackend.provides == frozenset({"valve", "io"})


def test_a_real_plc_is_refused_in_a_lock_step_run():
    context = DriverContext(robot=PAINT6, control_period_s=DT, simulated_time=True)
    with pytest.raises(ConfigError, match="real PLC runs on wall-clock time"):
        ModbusPlcBackend.create(ModbusPlcOptions(simulate=False), context)


def test_configure_fails_in_one_line_without_a_plc():
    context = DriverContext(robot=PAINT6, control_period_s=DT, simulated_time=False)
    be = ModbusPlcBackend.create(
        ModbusPlcOptions(port=1, reconnect_tries=2, reconnect_backoff_s=0.01), context
    )
    r = be.configure()
    assert not r and "cannot connect to 127.0.0.1:1" in r.error and "\n" not in r.error
    assert be.state is Lifecycle.FAULT
    assert [w for w in be.warnings if "try 1/2 failed" in w] and "try 2/2" in be.warnings[-1]
    be.close()


def test_configure_names_the_address_of_an_exception_answer():
    context = DriverContext(robot=PAINT6, control_period_s=DT, simulated_time=True)
    be = ModbusPlcBackend.create(ModbusPlcOptions(simulate=True), context)
    try:
        be.plc = None
        from drivers.modbus_plc.plc_sim import SimulatedPlc

        # a PLC program that faults every read of the pressure register
        plc = SimulatedPlc(be.options.register_map, clock="external")
        plc.inject("exception", table="input_register", address=2, code=2)
        be.plc = plc
        be.plc.start()
        be.options = be.options.model_copy(update={"simulate": False, "port": plc.address[1]})
        r = be.configure()
        assert not r
        assert "feedback.paint_pressure at input_register 2" in r.error
        assert "exception 2 (illegal data address)" in r.error
    finally:
        be.close()


def test_lock_step_run_completes_and_reports_modbus_figures(tmp_path):
    summary, events, report, plc, _ = run(tmp_path)
    assert summary.completed, summary.stop_reason
    assert report["round_trip_ms_configure"]["n"] == 300
    for key in ("p50", "p99", "max"):
        assert report["round_trip_ms_run"][key] > 0
    assert report["valve_command_latency_ms"]["n"] == 2  # one open, one close
    assert report["worker"]["exchanges"] >= summary.cycles
    (stroke,) = report["valve_per_stroke"]
    assert stroke["commanded_s"] == pytest.approx(CLOSE_S - OPEN_S, abs=1e-9)
    # paint flowed at the PLC exactly the planned time (open + 60 ms ... close + 40 ms)
    assert stroke["plc_valve_minus_planned_ms"] == pytest.approx(0.0, abs=1e-6)
    assert stroke["reported_minus_planned_ms"] == pytest.approx(0.0, abs=1e-6)
    assert not plc.plc.program.watchdog_trips


@pytest.mark.parametrize(
    ("kind", "params", "reason"),
    [
        ("no_answer", {}, LINK_FAILED),
        ("drop_connection", {}, LINK_FAILED),
        ("slow_answers", {"delay_s": 0.15}, LINK_FAILED),  # past the 100 ms request timeout
        ("exception", {"table": "discrete_input", "address": 2, "code": 4}, "exception 4"),
        ("valve_stuck_open", {}, "valve position disagrees"),
        ("pressure_drop", {"pressure_bar": 0.2}, "paint pressure low"),
        ("estop", {}, "E-stop pressed"),
        ("door_open", {}, "booth door open"),
        ("kill", {}, LINK_FAILED),
    ],
)
def test_each_plc_fault_mid_stroke_ends_in_a_safe_stop(tmp_path, kind, params, reason):
    timeout = {"timeout_s": 0.1} if kind == "slow_answers" else {}  # answers come in 150 ms
    summary, events, report, plc, arm_enabled = run(tmp_path, **timeout, **fault(kind, **params))
    stopped_safely(summary, events, plc, arm_enabled)
    assert re.search(reason, summary.stop_reason), summary.stop_reason
    if kind != "valve_stuck_open":  # that one shows at the planned close
        assert summary.duration_s < CLOSE_S  # stopped mid-stroke
    if kind in ("no_answer", "drop_connection", "slow_answers", "kill"):
        # the link failed: the run log says the PLC watchdog is what closes the valve
        assert "watchdog closes the valve" in json.dumps(events)
    if report["link_lost"]:
        assert plc.plc.program.watchdog_trips


def test_valve_stuck_closed_is_caught_before_paint_is_expected(tmp_path):
    summary, events, _, plc, arm_enabled = run(tmp_path, **fault("valve_stuck_closed", 0.3))
    stopped_safely(summary, events, plc, arm_enabled)
    # the PLC's own position monitor (fault 2) or the executor's check, whichever first
    assert "valve" in summary.stop_reason


def test_plc_killed_mid_stroke_valve_closes_within_the_watchdog_time(tmp_path):
    """Lock-step: the PLC clock is the simulated clock, so the figure is exact."""
    kill_at = 1.0
    summary, events, report, plc, arm_enabled = run(tmp_path, **fault("kill", kill_at))
    stopped_safely(summary, events, plc, arm_enabled)
    program = plc.plc.program
    (opened, _), (closed, flowing) = program.valve_events[-2:]
    assert opened < kill_at and not flowing
    # last heartbeat <= kill time; the watchdog trips after watchdog_s, the needle closes after
    # its close delay; one control period of slack for where the kill lands in a cycle
    assert closed - kill_at <= plc.watchdog_s + GUN_CLOSE + DT + 1e-9
    assert program.watchdog_trips[0] - kill_at <= plc.watchdog_s + DT + 1e-9
    assert report["link_lost"] and "valve" in json.dumps(events)


def test_plc_killed_mid_stroke_in_real_time(tmp_path):
    """Real time, host clock on both sides. Wide margins: this shared VM runs at load
    averages of 6-7 on 2 cores, where a thread can wait 100+ ms for the CPU."""
    wd = 0.3
    summary, events, report, plc, arm_enabled = run(
        tmp_path,
        realtime=True,
        timeout_s=1.0,
        watchdog_s=wd,
        max_snapshot_age_s=0.5,
        **fault("kill", 1.0),
    )
    stopped_safely(summary, events, plc, arm_enabled)
    program = plc.plc.program
    ((killed_at, kind),) = plc.plc.fired
    assert kind == "kill"
    (opened, _), (closed, flowing) = program.valve_events[-2:]
    assert opened < killed_at < closed and not flowing  # killed mid-stroke, then closed
    trip = program.watchdog_trips[0]
    assert trip - killed_at <= wd + 0.3  # the last heartbeat came before the kill
    assert closed - trip <= GUN_CLOSE + 0.3  # + a 1 ms scan, and the host
    assert "watchdog closes the valve" in json.dumps(events)


def test_slow_answers_in_real_time_make_the_snapshot_too_old(tmp_path):
    """Answers 50 ms late (a write takes two datastore calls: 100 ms), within the 1 s
    request timeout: an exchange takes 200 ms, so the snapshot ages past 100 ms; real time."""
    summary, events, report, plc, arm_enabled = run(
        tmp_path,
        realtime=True,
        timeout_s=1.0,
        watchdog_s=0.5,
        max_snapshot_age_s=0.1,
        **fault("slow_answers", 1.0, delay_s=0.05),
    )
    stopped_safely(summary, events, plc, arm_enabled)
    assert "no answer from PLC for" in summary.stop_reason
    assert report["link_lost"] is None  # the link held: the valve was closed by command
    assert not plc.plc.program.watchdog_trips


def test_reset_after_a_lost_link_reconnects(tmp_path):
    be, plc = cell()
    try:
        plc.plc.inject("drop_connection")
        for k in range(200):
            be.cycle(k * DT, DT)
            if plc.worker.lost:
                break
        assert plc.worker.lost and plc.io.read().fault
        plc.error("link lost")
        assert plc.state is Lifecycle.FAULT
        r = plc.reset()
        assert r, r.error
        assert plc.worker.lost is None
        be.cycle(1.0, DT)
        assert plc.io.read().fault is None or "not ready" in plc.io.read().fault
    finally:
        be.close()


def test_only_mapped_commands_are_written(tmp_path):
    be, plc = cell()
    try:
        with pytest.raises(KeyError):
            plc.worker.set_command("plc_ready", True)
        r = plc.valve.set_flow(flow=1.5)
        assert not r and "outside [0, 1]" in r.error
        assert plc.valve.set_flow(flow=0.7, atomising_air=0.5)
        be.cycle(0.0, DT)
        assert plc.plc.program._get(plc.options.register_map.commands.flow_setpoint) == 0.7
    finally:
        be.close()


def test_options_are_checked_in_one_line():
    from pydantic import ValidationError

    for bad, match in (
        ({"plc": {"watchdog_s": 0.1}}, "set watchdog_s of the driver"),
        ({"simulate": True, "transport": "rtu", "serial": {"port": "/dev/x"}}, "not RTU"),
        ({"valve_lead_s": 2.0}, "valve_lead_s"),
        ({"transport": "tls"}, "tls needs tls"),
    ):
        with pytest.raises(ValidationError, match=match):
            ModbusPlcOptions(**bad)
