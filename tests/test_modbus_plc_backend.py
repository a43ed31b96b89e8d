"""modbus-plc on the HAL: a cell with the arm on the ``fake`` driver and the valve and cell
I/O on the simulated PLC (drivers.sim_plc) over Modbus/TCP loopback. Every injected PLC fault
mid-run ends in a safe stop with the valve shut (by command, by the PLC's supply shut-off or
by its heartbeat watchdog, which the log says) and the arm halted and disabled; every ending
of a program leaves the PLC with the valve closed, the air off and the program ended, as the
PLC itself recorded what it was sent.

Lock-step runs (simulated time) are deterministic on the simulated clock; the real-time runs
use wide margins (this VM has 20-45 ms hiccups)."""

from __future__ import annotations

import json
import logging
import os
import re
import signal
import socket
import threading
import time

import numpy as np
import pytest
from modbus_plc_helpers import (
    CLOSE_S,
    DT,
    GUN_CLOSE,
    GUN_OPEN,
    OPEN_S,
    PAINT6,
    SETPOINTS,
    plc_cell,
    start_plc,
    sweep,
)
from pydantic import ValidationError

from drivers.modbus_plc.backend import ModbusPlcBackend, ModbusPlcOptions
from stack.errors import ConfigError
from stack.hal.builder import active_cell
from stack.hal.executor import Executor, ExecutorOptions, PreflightError
from stack.hal.interfaces import DriverContext, Lifecycle
from stack.hal.registry import driver_class
from stack.motion.setpoints import PaintSetpoints
from stack.scenario.hardware import device_model

# a stale snapshot or a lost connection, whichever the worker / the deadline sees first
LINK_FAILED = "no answer from PLC|connection to the PLC lost"
# the default map with the program handshake (docs/plc.md, optional entries)
HANDSHAKE = {"commands": {"program_active": {"table": "coil", "address": 4}}}


def with_handshake() -> dict:
    from drivers.modbus_plc.regmap import default_map

    m = default_map().model_dump(mode="json", exclude_none=True)
    m["commands"].update(HANDSHAKE["commands"])
    return m


def run(tmp_path, realtime=False, plc=None, traj=None, **options):
    cell, driver, device = plc_cell(realtime, plc=plc, **options)
    # 200 ms: a loaded shared host; the valve windows follow the trajectory's delays
    opt = ExecutorOptions(watchdog_periods=50 if realtime else 2.0)
    try:
        summary = Executor(cell, traj or sweep(), opt, log_dir=tmp_path, realtime=realtime).run()
        events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
        report = cell.run_report()["modbus-plc"]
        arm_enabled = cell.arm.read().enabled
    finally:
        cell.close()
        device.close()
    return summary, events, report, device, arm_enabled


def fault(kind: str, at_s: float = 1.0, **params) -> dict:
    """A simulated-PLC fault ``at_s`` after the program starts (the run starts there)."""
    return {"faults": [{"kind": kind, "at_s": at_s, **params}]}


def stopped_safely(summary, events, device, arm_enabled) -> None:
    assert not summary.completed and summary.stop_reason
    assert not device.paint_flowing(), "paint still flows at the PLC"
    assert not arm_enabled and not summary.final_arm_enabled
    steps = [e.get("step") for e in events if e["event"] == "safe_stop"]
    assert "motion halted" in steps and "drives disabled" in steps
    assert "valve closed" not in steps  # only what the valve's feedback confirmed


def test_entry_point_and_options_are_registered():
    assert driver_class("modbus-plc") is ModbusPlcBackend
    assert ModbusPlcBackend.provides == frozenset({"valve", "io"})


def test_options_are_checked_in_one_line_and_moved_keys_say_where_they_went():
    for bad, match in (
        ({"simulate": True}, "simulated: section"),
        ({"plc": {"faults": []}}, "simulated.valve"),
        ({"atomising_air_setpoint": 0.6}, "gun.atomising_air in robot.yaml"),
        ({"valve_lead_s": 2.0}, "valve_lead_s"),
        ({"transport": "tls"}, "tls needs tls"),
    ):
        with pytest.raises(ValidationError, match=match):
            ModbusPlcOptions(**bad)


def test_a_real_plc_is_refused_in_a_lock_step_run():
    context = DriverContext(robot=PAINT6, control_period_s=DT, simulated_time=True)
    with pytest.raises(ConfigError, match="real PLC runs on wall-clock time"):
        ModbusPlcBackend.create(ModbusPlcOptions(), context)
    simulated = DriverContext(robot=PAINT6, simulated_time=True, simulated_roles=frozenset({"io"}))
    assert ModbusPlcBackend.create(ModbusPlcOptions(), simulated).stepped


def test_an_unreachable_plc_is_one_line_and_pymodbus_logs_go_to_the_run_folder(tmp_path, capfd):
    """Issue 19.7: no library lines on the terminal; the error says refused."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    context = DriverContext(robot=PAINT6, control_period_s=DT, simulated_time=False,
                            log_dir=tmp_path)  # fmt: skip
    be = ModbusPlcBackend.create(
        ModbusPlcOptions(port=port, reconnect_tries=2, reconnect_backoff_s=0.01), context
    )
    r = be.configure()
    be.close()
    assert not r and f"cannot connect to 127.0.0.1:{port}" in r.error and "\n" not in r.error
    assert "connection refused: nothing listens" in r.error
    assert be.state is Lifecycle.FINALIZED
    assert [w for w in be.warnings if "try 1/2 failed" in w] and "try 2/2" in be.warnings[-1]
    out, err = capfd.readouterr()
    assert out == "" and err == "", (out, err)
    assert "Connection to" in (tmp_path / "modbus.log").read_text()  # pymodbus' own line
    assert logging.getLogger("pymodbus").propagate  # released at close


def test_configure_names_the_address_of_an_exception_answer():
    from stack.hal.faults import FaultSpec

    entry = ModbusPlcOptions()
    device, port = start_plc(entry, realtime=True)
    try:
        # a PLC program that faults every read of the pressure register
        device.inject(FaultSpec(kind="plc_exception", table="input_register", address=2, code=2))
        context = DriverContext(robot=PAINT6, control_period_s=DT, simulated_time=False)
        be = ModbusPlcBackend.create(entry.model_copy(update={"port": port}), context)
        r = be.configure()
        be.close()
        assert not r
        assert "feedback.paint_pressure at input_register 2" in r.error
        assert "exception 2 (illegal data address)" in r.error
    finally:
        device.close()


def test_lock_step_run_completes_with_the_planned_set_points_and_measured_valve_delays(tmp_path):
    summary, events, report, device, _ = run(tmp_path)
    assert summary.completed, summary.stop_reason
    assert report["round_trip_ms_configure"]["n"] == 300
    for key in ("p50", "p99", "max"):
        assert report["round_trip_ms_run"][key] > 0
    assert report["valve_command_latency_ms"]["n"] == 2  # one open, one close
    assert report["worker"]["exchanges"] >= summary.cycles
    (stroke,) = report["valve_per_stroke"]
    assert stroke["commanded_s"] == pytest.approx(CLOSE_S - OPEN_S, abs=1e-9)
    # the simulated valve has the gun's delays; the link sees them to its resolution
    assert stroke["open_delay_ms"] == pytest.approx(GUN_OPEN * 1e3, abs=DT * 1e3 + 1e-6)
    assert stroke["close_delay_ms"] == pytest.approx(GUN_CLOSE * 1e3, abs=DT * 1e3 + 1e-6)
    assert report["valve_delays_ms"]["declared"] == {"open": 60.0, "close": 40.0}
    # paint flowed at the PLC exactly the planned time (open + 60 ms ... close + 40 ms)
    (on, off) = [e["t"] for e in device.report()["paint_flow_events"]]
    assert off - on == pytest.approx(CLOSE_S - OPEN_S + GUN_CLOSE - GUN_OPEN, abs=1e-9)
    # what was commanded: the plan's set-points, once, before anything moved
    (sp,) = report["commanded"]["setpoints"]
    assert (sp["flow_setpoint"], sp["atomising_air_setpoint"], sp["fan_air_setpoint"]) == (
        0.5, 0.6, 0.4,
    )  # fmt: skip
    received = device.received()
    opened = next(
        i for i, e in enumerate(received) if e.get("signal") == "valve_open" and e["value"]
    )
    flows = [e["value"] for e in received[:opened] if e.get("signal") == "flow_setpoint"]
    assert flows == [0.5]  # nothing but the plan's flow, written before the first open
    assert not device.program.watchdog_trips


@pytest.mark.parametrize(
    ("kind", "params", "reason"),
    [
        ("plc_no_answer", {}, LINK_FAILED),
        ("plc_link_drop", {}, LINK_FAILED),
        ("plc_slow_answers", {"delay_s": 0.15}, LINK_FAILED),  # past the 100 ms timeout
        ("plc_exception", {"table": "discrete_input", "address": 2, "code": 4}, "exception 4"),
        ("valve_stuck_open", {}, "valve position disagrees"),
        ("pressure_drop", {"pressure_bar": 0.2}, "paint pressure low"),
        ("estop", {}, "E-stop pressed"),
        ("door_open", {}, "booth door open"),
        ("plc_kill", {}, LINK_FAILED),
    ],
)
def test_each_plc_fault_mid_stroke_ends_in_a_safe_stop(tmp_path, kind, params, reason):
    timeout = {"timeout_s": 0.1} if kind == "plc_slow_answers" else {}
    summary, events, report, device, arm_enabled = run(
        tmp_path, plc=fault(kind, **params), **timeout
    )
    stopped_safely(summary, events, device, arm_enabled)
    assert re.search(reason, summary.stop_reason), summary.stop_reason
    if kind != "valve_stuck_open":  # that one shows at the planned close
        assert summary.duration_s < CLOSE_S  # stopped mid-stroke
    if report["link_lost"]:
        # the link failed: the log says the PLC watchdog is what closes the valve, never that
        # the valve closed without its feedback
        assert "watchdog closes" in json.dumps(events)
        assert any("not confirmed" in e.get("reason", "") for e in events if e["event"] == "fault")
        assert device.program.watchdog_trips


def test_valve_stuck_closed_is_caught_before_paint_is_expected(tmp_path):
    summary, events, _, device, arm_enabled = run(tmp_path, plc=fault("valve_stuck_closed", 0.3))
    stopped_safely(summary, events, device, arm_enabled)
    assert "valve" in summary.stop_reason


def test_plc_killed_mid_stroke_valve_closes_within_the_watchdog_time(tmp_path):
    """Lock-step: the PLC clock is the simulated clock, so the figure is exact."""
    summary, events, report, device, arm_enabled = run(tmp_path, plc=fault("plc_kill", 1.0))
    stopped_safely(summary, events, device, arm_enabled)
    program = device.program
    ((killed_at, _),) = device.fired
    (opened, _), (closed, flowing) = program.valve_events[-2:]
    assert opened < killed_at and not flowing
    # last heartbeat <= kill time; the watchdog trips after watchdog_s, the needle closes
    # after its close delay; one control period of slack for where the kill lands in a cycle
    assert closed - killed_at <= device.watchdog_s + GUN_CLOSE + DT + 1e-9
    assert program.watchdog_trips[0] - killed_at <= device.watchdog_s + DT + 1e-9
    assert report["link_lost"]
    text = json.dumps(events)
    assert "valve close sent, not confirmed" in text
    assert "watchdog closes it within 60 ms of the last heartbeat (20 ms watchdog + 40 ms" in text


REAL_TIME = {"timeout_s": 1.0, "watchdog_s": 0.3, "max_snapshot_age_s": 0.5}


def test_plc_killed_mid_stroke_in_real_time(tmp_path):
    """Real time, host clock on both sides, the I/O worker in its own process. Wide margins:
    this shared VM runs at load averages of 6-11 on 2 cores."""
    summary, events, report, device, arm_enabled = run(
        tmp_path, realtime=True, plc=fault("plc_kill", 1.0), **REAL_TIME
    )
    stopped_safely(summary, events, device, arm_enabled)
    assert report["io_worker"] == "process"
    program = device.program
    ((killed_at, kind),) = device.fired
    assert kind == "plc_kill"
    (opened, _), (closed, flowing) = program.valve_events[-2:]
    assert opened < killed_at < closed and not flowing  # killed mid-stroke, then closed
    trip = program.watchdog_trips[0]
    assert trip - killed_at <= 0.3 + 0.3  # the last heartbeat came before the kill
    assert closed - trip <= GUN_CLOSE + 0.3  # + a 1 ms scan, and the host
    assert "watchdog closes" in json.dumps(events)


def test_slow_answers_in_real_time_make_the_snapshot_too_old(tmp_path):
    """Answers 50 ms late (a write takes two datastore calls: 100 ms), within the 1 s
    request timeout: an exchange takes 200 ms, so the snapshot ages past 100 ms."""
    summary, events, report, device, arm_enabled = run(
        tmp_path,
        realtime=True,
        plc=fault("plc_slow_answers", 1.0, delay_s=0.05),
        timeout_s=1.0,
        watchdog_s=0.5,
        max_snapshot_age_s=0.1,
    )
    stopped_safely(summary, events, device, arm_enabled)
    assert "no answer from PLC for" in summary.stop_reason
    assert report["link_lost"] is None  # the link held: the valve was closed by command
    assert not device.program.watchdog_trips


def test_reset_after_a_lost_link_reconnects():
    from stack.hal.faults import FaultSpec

    cell, driver, device = plc_cell()
    try:
        device.inject(FaultSpec(kind="plc_link_drop"))
        for k in range(200):
            cell.cycle(k * DT, DT)
            if driver.worker.lost:
                break
        assert driver.worker.lost and driver.io.read().fault
        driver.error("link lost")
        assert driver.state is Lifecycle.FAULT
        r = driver.reset()
        assert r, r.error
        assert driver.worker.lost is None
        cell.cycle(1.0, DT)
        assert driver.io.read().fault is None or "not ready" in driver.io.read().fault
    finally:
        cell.close()
        device.close()


def test_only_mapped_commands_are_written_and_the_valve_never_opens_at_zero_flow():
    cell, driver, device = plc_cell()
    try:
        with pytest.raises(KeyError):
            driver.worker.set_command("plc_ready", True)
        r = driver.valve.set_flow(flow=1.5)
        assert not r and "outside [0, 1]" in r.error
        r = driver.valve.write(0.0, DT, True)
        assert not r and "0 %" in r.error and "flow_fraction or flow_ml_min" in r.error
        assert driver.valve.set_flow(flow=0.7, atomising_air=0.5, fan_air=0.2)
        cell.cycle(0.0, DT)
        assert device.signal("commands.flow_setpoint") == 0.7
        assert device.signal("commands.fan_air_setpoint") == 0.2
        assert driver.valve.write(0.0, DT, True)
    finally:
        cell.close()
        device.close()


def test_a_stroke_whose_planned_flow_changes_gets_it_before_its_opening(tmp_path):
    windows = [(0.3, 0.7), (1.0, 1.4)]
    sp = PaintSetpoints(flow=0.5, atomising_air=0.6, fan_air=0.4, stroke_flow={1: 0.8})
    summary, _, _, device, _ = run(tmp_path, traj=sweep(setpoints=sp, windows=windows))
    assert summary.completed, summary.stop_reason
    writes = [(e["signal"], e["value"]) for e in device.received()
              if e.get("signal") in ("flow_setpoint", "valve_open")]  # fmt: skip
    assert writes == [("valve_open", False), ("flow_setpoint", 0.5), ("valve_open", True),
                      ("valve_open", False), ("flow_setpoint", 0.8), ("valve_open", True),
                      ("valve_open", False)]  # fmt: skip


# ---------------------------------------------------------------------------------- endings
END = {"post_purge_s": 0.2, **REAL_TIME}


def _devices(**plc_options):
    """hardware: entries as the scenario makes them (arm fake, valve + io one PLC)."""
    plc = device_model("modbus-plc")(register_map=with_handshake(), **END, **plc_options)
    return {"arm": device_model("fake")(), "valve": plc, "io": plc}


def _ending(tmp_path, body, plc_settings=None, traj=None):
    """The cell opened by the one builder (stack.hal.builder.active_cell) in real time
    against the simulated PLC, ``body(cell, traj)`` run inside; what the PLC received."""
    probe = device_model("modbus-plc")(register_map=with_handshake(), **END)
    device, port = start_plc(probe, realtime=True, **(plc_settings or {}))
    devices = _devices(port=port)
    traj = traj or sweep()
    context = DriverContext(robot=PAINT6, control_period_s=DT, initial_q=sweep().q[0],
                            simulated_time=False, log_dir=tmp_path)  # fmt: skip
    outcome = None
    try:
        with active_cell(devices, context) as cell:
            outcome = body(cell, traj)
    except (PreflightError, RuntimeError) as exc:
        outcome = exc
    time.sleep(0.5)  # past the 300 ms watchdog: the heartbeat has stopped with the driver
    device.close()
    return outcome, device


def _ended_cleanly(device, valve_opened: bool) -> None:
    """What the PLC saw at the end: valve closed, (post-purge), air off, program ended,
    nothing after but the heartbeat, which then stopped without tripping the watchdog."""
    got = [e for e in device.received() if not e.get("refused")]
    names = [e["signal"] for e in got]
    end = max(i for i, n in enumerate(names) if n == "program_active")
    assert got[end]["value"] is False
    assert all(n == "heartbeat" for n in names[end + 1 :]), names[end:]
    last = {}
    for e in got[:end]:
        last[e["signal"]] = e
    assert last["valve_open"]["value"] is False
    assert last["atomising_air_on"]["value"] is False and last["fan_air_on"]["value"] is False
    close_t = last["valve_open"]["t"]
    air_t = max(last["atomising_air_on"]["t"], last["fan_air_on"]["t"])
    assert close_t <= air_t <= got[end]["t"]
    if valve_opened:
        assert air_t - close_t >= END["post_purge_s"] + GUN_CLOSE - 1e-3
        first_open = next(e for e in got if e["signal"] == "valve_open" and e["value"])
        flows = [e["value"] for e in got if e["signal"] == "flow_setpoint"
                 and e["t"] <= first_open["t"]]  # fmt: skip
        assert flows and flows[-1] == SETPOINTS.flow  # never 0 % flow while spraying
    r = device.report()
    assert not r["watchdog_trips_s"] and r["fault_code"] == 0 and r["program_active"] is False
    assert not r["paint_flowing"] and r["atomising_air"] == 0.0


def _execute(cell, traj, tmp_path):
    return Executor(cell, traj, ExecutorOptions(watchdog_periods=50), log_dir=tmp_path,
                    realtime=True).run()  # fmt: skip


def test_every_ending_normal_end(tmp_path):
    summary, device = _ending(tmp_path, lambda cell, traj: _execute(cell, traj, tmp_path))
    assert summary.completed, summary.stop_reason
    _ended_cleanly(device, valve_opened=True)


def test_every_ending_safe_stop(tmp_path):
    summary, device = _ending(
        tmp_path, lambda cell, traj: _execute(cell, traj, tmp_path), fault("estop", 1.0)
    )
    assert "E-stop" in summary.stop_reason
    _ended_cleanly(device, valve_opened=True)


def test_every_ending_refusal_after_activate(tmp_path):
    traj = sweep()
    traj.q[:, 1] += 0.3  # the arm stands 17 deg from the start: refused at preflight
    outcome, device = _ending(tmp_path, lambda cell, t: _execute(cell, t, tmp_path), traj=traj)
    assert isinstance(outcome, PreflightError) and "from the trajectory start" in str(outcome)
    _ended_cleanly(device, valve_opened=False)


def test_every_ending_ctrl_c(tmp_path):
    def body(cell, traj):
        threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGINT)).start()
        return _execute(cell, traj, tmp_path)

    summary, device = _ending(tmp_path, body)
    assert summary.stop_reason == "interrupted (SIGINT)"
    _ended_cleanly(device, valve_opened=True)


def test_every_ending_an_exception(tmp_path):
    def body(cell, traj):
        assert cell.valve.set_flow(flow=SETPOINTS.flow)
        assert cell.valve.write(0.0, DT, True)  # mid-program, the valve open ...
        time.sleep(0.3)
        raise RuntimeError("a bug in the job")  # ... and the job dies

    outcome, device = _ending(tmp_path, body)
    assert isinstance(outcome, RuntimeError)
    _ended_cleanly(device, valve_opened=True)


def test_a_map_without_program_active_expects_the_watchdog_to_trip_and_says_so(tmp_path):
    """A PLC programmed to the contract before the handshake keeps working; the stack notes
    (not a fault) that its watchdog trips after the heartbeat stops."""
    cell, driver, device = plc_cell(True, **REAL_TIME)
    try:
        summary = _execute(cell, sweep(), tmp_path)
        assert summary.completed, summary.stop_reason
        assert not summary.faults
        cell.close()
        (note,) = driver.run_report()["commanded"]["notes"]
        assert "no program_active" in note and "expected" in note
        assert [s["step"] for s in driver.end_of_program] == [
            "valve closed", "post-purge", "air off", "program ended"
        ]  # fmt: skip
        time.sleep(0.6)
        assert device.program.watchdog_trips  # tripped after the driver closed, as announced
    finally:
        cell.close()
        device.close()


def test_run_report_is_json(tmp_path):
    _, _, report, _, _ = run(tmp_path)
    json.dumps(report)
    assert np.isfinite(report["valve_lead_s"])
