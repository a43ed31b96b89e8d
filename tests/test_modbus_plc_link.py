"""The driver's Modbus link and its I/O workers (thread and process) against the simulated
PLC over real Modbus/TCP on loopback: exception texts naming the address, writes refused
before the wire, a lost link that stays lost, refused vs timed-out connects, TLS pinning, the
process worker's snapshot, command latency and heartbeat hold."""

from __future__ import annotations

import shutil
import socket
import subprocess
import time
from types import SimpleNamespace

import pytest

from drivers.modbus_plc.link import Link, LinkLost, LinkOptions, PlcException, WriteRefused
from drivers.modbus_plc.process_worker import ProcessWorker
from drivers.modbus_plc.regmap import Point, default_map
from drivers.modbus_plc.worker import IoWorker
from drivers.sim_plc import SimPlcOptions, Simulator
from stack.hal.faults import FaultSpec

MAP = default_map()
C, F = MAP.commands, MAP.feedback


def start_plc(clock="external", watchdog_s=None, **settings):
    device = SimpleNamespace(register_map=MAP, host="127.0.0.1", port=0, device_id=1,
                             watchdog_s=watchdog_s, transport="tcp")  # fmt: skip
    context = SimpleNamespace(robot=None, control_period_s=0.004, clock=clock)
    plc = Simulator.create(device, SimPlcOptions(**settings), context)
    return plc, plc.start()["modbus"]["port"]


@pytest.fixture
def stepped():
    """A PLC on an external clock and a connected link."""
    plc, port = start_plc()
    link = Link(LinkOptions(port=port, timeout_s=0.5), MAP)
    link.connect()
    yield plc, link
    link.close()
    plc.close()


def test_exception_on_an_address_names_the_address_and_the_meaning(stepped):
    plc, link = stepped
    plc.inject(FaultSpec(kind="plc_exception", table="input_register", address=2, code=4))
    with pytest.raises(PlcException) as info:
        link.read_point("paint_pressure", F.paint_pressure)
    text = str(info.value)
    assert "exception 4 (server device failure)" in text and "input_register 2" in text
    assert link.read_point("valve_open", F.valve_open) is False  # other tables answer
    plc.clear("plc_exception")
    assert link.read_point("paint_pressure", F.paint_pressure) == [300]


def test_writes_outside_the_commands_are_refused_by_driver_and_plc(stepped):
    plc, link = stepped
    not_mapped = Point(table="holding_register", address=40, type="uint16")
    with pytest.raises(WriteRefused, match="not a command"):
        link.write_point("x", not_mapped, [1])
    with pytest.raises(WriteRefused):  # a feedback address is not a command either
        link.write_point("fault_code", F.fault_code, [0])
    r = link.client.write_register(40, 1, device_id=1)  # the PLC refuses too
    assert r.isError() and r.exception_code == 2


def test_no_answer_is_a_lost_link_and_the_link_refuses_further_requests(stepped):
    plc, link = stepped
    link.opt.__dict__["timeout_s"] = 0.2  # frozen model: tests only
    plc.inject(FaultSpec(kind="plc_no_answer"))
    t0 = time.monotonic()
    with pytest.raises(LinkLost):
        link.read_point("valve_open", F.valve_open)
    assert time.monotonic() - t0 < 5.0
    plc.clear("plc_no_answer")
    with pytest.raises(LinkLost):  # declared lost: no silent reconnect
        link.read_point("valve_open", F.valve_open)
    link.connect()  # explicitly, between runs
    assert link.read_point("valve_open", F.valve_open) is False


def test_dropped_connection_is_a_lost_link(stepped):
    plc, link = stepped
    assert link.read_point("valve_open", F.valve_open) is False
    plc.inject(FaultSpec(kind="plc_link_drop"))
    time.sleep(0.05)
    with pytest.raises(LinkLost):
        link.read_point("valve_open", F.valve_open)


def test_an_unreachable_plc_says_refused_or_timed_out_in_one_line():
    """Issue 19.7: which of the two, not "refused or timed out"."""
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(LinkLost) as info:
        Link(LinkOptions(port=port, timeout_s=0.2), MAP).connect()
    text = str(info.value)
    assert f"cannot connect to 127.0.0.1:{port}" in text and "connection refused" in text
    assert "timed out" not in text and "\n" not in text
    with socket.socket() as s:  # listening, never accepting: a full backlog does not answer
        s.bind(("127.0.0.1", 0))
        s.listen(0)
        port = s.getsockname()[1]
        fillers = []
        try:
            for _ in range(8):
                f = socket.socket()
                f.setblocking(False)
                f.connect_ex(("127.0.0.1", port))
                fillers.append(f)
            with pytest.raises(LinkLost) as info:
                Link(LinkOptions(port=port, timeout_s=0.2), MAP).connect()
        finally:
            for f in fillers:
                f.close()
    assert "timed out after 0.2 s" in str(info.value), str(info.value)


def test_host_clock_watchdog_closes_the_valve_when_the_plc_is_killed():
    """Free-running PLC, the thread worker at 4 ms; the server killed with the valve open."""
    wd = 0.1  # wide: this VM has 20-45 ms hiccups
    plc, port = start_plc("host", watchdog_s=wd)
    link = Link(LinkOptions(port=port, timeout_s=1.0), MAP)
    link.connect()
    worker = IoWorker(link, MAP, 0.004, watchdog_s=wd)
    worker.start()
    try:
        worker.set_command("flow_setpoint", 0.5)
        worker.set_command("valve_open", True)
        deadline = time.monotonic() + 3.0
        while not plc.paint_flowing() and time.monotonic() < deadline:
            time.sleep(0.002)
        assert plc.paint_flowing()
        plc.inject(FaultSpec(kind="plc_kill"))
        t_kill = time.monotonic()
        while plc.paint_flowing() and time.monotonic() < t_kill + 2.0:
            time.sleep(0.001)
        assert not plc.paint_flowing()
        # watchdog + close delay, plus the worker's last period and the host
        assert time.monotonic() - t_kill < wd + 0.04 + 0.3
        assert plc.program.watchdog_trips
        deadline = time.monotonic() + 1.0
        while worker.running and time.monotonic() < deadline:
            time.sleep(0.005)
        assert not worker.running and worker.lost  # no reconnect inside the run
    finally:
        worker.stop()
        link.close()
        plc.close()


def test_opening_sends_the_set_points_before_the_valve_and_a_close_comes_first(stepped):
    plc, link = stepped
    w = IoWorker(link, MAP, 0.004, stepped=True)
    w.exchange(0.0)
    w.set_command("valve_open", True)
    w.set_command("flow_setpoint", 0.5)
    w.exchange(0.004)
    w.set_command("flow_setpoint", 0.3)
    w.set_command("valve_open", False)
    w.exchange(0.008)
    names = [e["signal"] for e in plc.received() if e["signal"] != "heartbeat"]
    assert names[-4:] == ["flow_setpoint", "valve_open", "valve_open", "flow_setpoint"]


def test_the_process_worker_keeps_the_plc_ready_and_commands_it_without_blocking():
    plc, port = start_plc("host", watchdog_s=0.3)
    w = ProcessWorker(LinkOptions(port=port, timeout_s=1.0), MAP, 0.004, watchdog_s=0.3)
    try:
        w.start()
        assert w.snapshot.values["plc_ready"] is False or True  # published
        deadline = time.monotonic() + 3.0
        while not w.snapshot.values.get("plc_ready") and time.monotonic() < deadline:
            time.sleep(0.005)
        assert w.snapshot.values["plc_ready"] and w.snapshot.values["paint_pressure"] == 3.0
        t0 = time.perf_counter()
        for name, value in (
            ("flow_setpoint", 0.5),
            ("atomising_air_on", True),
            ("valve_open", True),
        ):
            w.set_command(name, value)
        assert time.perf_counter() - t0 < 0.01  # the loop never waits on the link
        while not w.snapshot.values.get("valve_open") and time.monotonic() < deadline + 3:
            time.sleep(0.005)
        assert w.snapshot.values["valve_open"] and w.acked_value("valve_open") is True
        assert plc.signal("commands.flow_setpoint") == 0.5
        age = time.perf_counter() - w.snapshot.stamp
        assert 0 <= age < 0.5
        w.hold_heartbeat_now()  # the fail-safe: the PLC's watchdog closes the valve
        deadline = time.monotonic() + 3.0
        while plc.paint_flowing() and time.monotonic() < deadline:
            time.sleep(0.005)
        assert not plc.paint_flowing() and plc.program.watchdog_trips
        while w.snapshot.values.get("valve_open") and time.monotonic() < deadline:
            time.sleep(0.005)  # the worker's next read sees it closed (a loaded host: later)
        stats = w.refresh_stats()
        assert stats.exchanges > 10 and stats.valve_latency_s
        assert [(k, v) for _, k, v in stats.valve_trace] == [
            ("command", False),
            ("command", True),
            ("feedback", True),
            ("feedback", False),
        ]  # fmt: skip (closed at start, opened, the watchdog closed it)
    finally:
        w.stop()
        plc.close()
    assert not w.running and w.stats.stopped_at is not None


def test_the_process_worker_reports_an_unreachable_plc():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    w = ProcessWorker(LinkOptions(port=port, timeout_s=0.2), MAP, 0.004)
    with pytest.raises(LinkLost, match="connection refused"):
        w.start()


def _self_signed(tmp_path, name: str):
    key, cert = tmp_path / f"{name}.key", tmp_path / f"{name}.pem"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key)]
        + ["-out", str(cert), "-days", "2", "-subj", f"/CN={name}"],
        check=True,
        capture_output=True,
    )
    return cert, key


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl to make certificates")
def test_modbus_tcp_over_tls_with_the_plc_certificate_pinned(tmp_path):
    cert, key = _self_signed(tmp_path, "plc")
    other, _ = _self_signed(tmp_path, "impostor")
    plc, port = start_plc("host", tls_cert=str(cert), tls_key=str(key))
    try:
        tls = LinkOptions(transport="tls", port=port, tls={"ca_file": str(cert)})
        link = Link(tls, MAP)
        link.connect()
        assert link.read_point("paint_pressure", F.paint_pressure) == [300]
        link.close()
        wrong = LinkOptions(transport="tls", port=port, tls={"ca_file": str(other)})
        with pytest.raises(LinkLost, match="cannot connect"):
            Link(wrong, MAP).connect()
    finally:
        plc.close()


def test_rtu_without_a_serial_port_is_a_one_line_connect_error():
    opt = LinkOptions(transport="rtu", serial={"port": "/dev/does-not-exist"})
    with pytest.raises(LinkLost) as info:
        Link(opt, MAP).connect()
    assert "cannot connect to /dev/does-not-exist (RTU, device 1)" in str(info.value)
    assert "\n" not in str(info.value)
    with pytest.raises(ValueError, match="transport rtu needs serial"):
        LinkOptions(transport="rtu")
