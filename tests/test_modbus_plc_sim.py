"""The simulated PLC over real Modbus/TCP on loopback: PLC program, watchdog, faults, and
the driver's link and I/O worker against it."""

from __future__ import annotations

import shutil
import subprocess
import time

import pytest

from drivers.modbus_plc.link import Link, LinkLost, LinkOptions, PlcException, WriteRefused
from drivers.modbus_plc.plc_sim import PlcSimOptions, SimulatedPlc, watchdog_time_s
from drivers.modbus_plc.regmap import Point, default_map
from drivers.modbus_plc.worker import IoWorker

MAP = default_map()
C, F = MAP.commands, MAP.feedback


@pytest.fixture
def stepped():
    """A PLC on an external clock (advance_to) and a connected link."""
    with SimulatedPlc(MAP, PlcSimOptions(), control_period_s=0.004, clock="external") as plc:
        host, port = plc.address
        link = Link(LinkOptions(host=host, port=port, timeout_s=0.5), MAP)
        link.connect()
        yield plc, link
        link.close()


def _beat(link: Link, n: int) -> None:
    link.write_point("heartbeat", C.heartbeat, C.heartbeat.encode(n % 65536))


def test_default_watchdog_is_three_periods_and_at_least_20_ms():
    assert watchdog_time_s(0.004) == pytest.approx(0.020)
    assert watchdog_time_s(0.010) == pytest.approx(0.030)
    assert watchdog_time_s(0.004, 0.1) == 0.1


def test_server_listens_on_loopback_only_and_stops_cleanly():
    plc = SimulatedPlc(MAP)
    host, port = plc.start()
    assert host == "127.0.0.1" and port > 0
    plc.stop()
    plc.stop()  # idempotent
    link = Link(LinkOptions(host=host, port=port, timeout_s=0.2), MAP)
    with pytest.raises(LinkLost, match="cannot connect"):
        link.connect()


def test_not_ready_until_the_heartbeat_runs_then_valve_follows_with_its_delays(stepped):
    plc, link = stepped
    t, dt = 0.0, 0.004
    assert link.read_point("plc_ready", F.plc_ready) is False
    _beat(link, 1)
    plc.advance_to(t)
    assert link.read_point("plc_ready", F.plc_ready) is True
    link.write_point("valve_open", C.valve_open, True)
    opened_at = None
    for k in range(1, 40):
        t = k * dt
        plc.advance_to(t)
        _beat(link, k + 1)
        if opened_at is None and link.read_point("valve_open", F.valve_open):
            opened_at = t
    assert opened_at == pytest.approx(0.06 + dt, abs=dt + 1e-9)  # the gun's 60 ms open delay


def test_watchdog_closes_valve_drops_air_and_ready_and_needs_a_fresh_open(stepped):
    plc, link = stepped
    dt = 0.004
    link.write_point("atomising_air_on", C.atomising_air_on, True)
    link.write_point("valve_open", C.valve_open, True)
    for k in range(50):
        _beat(link, k)
        plc.advance_to(k * dt)
    assert plc.valve_flowing() and plc.program.atomising_air
    last_beat = 49 * dt
    closed_at = None
    for k in range(50, 100):  # heartbeat stops
        plc.advance_to(k * dt)
        if closed_at is None and not plc.valve_flowing():
            closed_at = k * dt
    assert plc.program.watchdog_trips[0] - last_beat == pytest.approx(0.020, abs=dt + 1e-9)
    assert closed_at - last_beat <= 0.020 + 0.040 + dt + 1e-9  # watchdog + close delay
    assert not plc.program.ready and not plc.program.atomising_air
    assert link.read_point("fault_code", F.fault_code) == [1]
    # heartbeat back: ready again, but the held 'open' does not reopen the valve
    for k in range(100, 140):
        _beat(link, k)
        plc.advance_to(k * dt)
    assert plc.program.ready and not plc.valve_flowing()
    link.write_point("valve_open", C.valve_open, False)
    link.write_point("valve_open", C.valve_open, True)
    for k in range(140, 180):
        _beat(link, k)
        plc.advance_to(k * dt)
    assert plc.valve_flowing()


def test_host_clock_watchdog_closes_valve_when_the_plc_is_killed():
    """Free-running PLC, driver worker at 4 ms; kill the server with the valve open."""
    wd = 0.1  # wide: this VM has 20-45 ms hiccups
    with SimulatedPlc(MAP, PlcSimOptions(watchdog_s=wd), control_period_s=0.004) as plc:
        host, port = plc.address
        link = Link(LinkOptions(host=host, port=port, timeout_s=1.0), MAP)
        link.connect()
        worker = IoWorker(link, MAP, 0.004, watchdog_s=wd)
        worker.start()
        try:
            worker.set_command("valve_open", True)
            deadline = time.monotonic() + 2.0
            while not plc.valve_flowing() and time.monotonic() < deadline:
                time.sleep(0.002)
            assert plc.valve_flowing()
            plc.kill()
            t_kill = time.monotonic()
            while plc.valve_flowing() and time.monotonic() < t_kill + 2.0:
                time.sleep(0.001)
            closed_after = time.monotonic() - t_kill
            assert not plc.valve_flowing()
            # watchdog + close delay, plus the worker's last period and the host (this shared
            # VM runs at load averages of 6-7 on 2 cores)
            assert closed_after < wd + 0.04 + 0.3
            assert plc.program.watchdog_trips
            deadline = time.monotonic() + 1.0
            while worker.running and time.monotonic() < deadline:
                time.sleep(0.005)
            assert not worker.running and worker.lost  # no reconnect inside the run
        finally:
            worker.stop()
            link.close()


def test_exception_on_an_address_names_the_address_and_the_meaning(stepped):
    plc, link = stepped
    plc.inject("exception", table="input_register", address=2, code=4)
    with pytest.raises(PlcException) as info:
        link.read_point("paint_pressure", F.paint_pressure)
    text = str(info.value)
    assert "exception 4 (server device failure)" in text and "input_register 2" in text
    assert link.read_point("valve_open", F.valve_open) is False  # other tables answer
    plc.clear("exception")
    assert link.read_point("paint_pressure", F.paint_pressure) == [300]


def test_writes_outside_the_commands_are_refused_by_driver_and_plc(stepped):
    plc, link = stepped
    not_mapped = Point(table="holding_register", address=40, type="uint16")
    with pytest.raises(WriteRefused, match="not a command"):
        link.write_point("x", not_mapped, [1])
    with pytest.raises(WriteRefused):  # a feedback address is not a command either
        link.write_point("fault_code", F.fault_code, [0])
    # the PLC refuses too (pymodbus client straight, as a foreign master would)
    r = link.client.write_register(3, 1, device_id=1)  # heartbeat: a command, accepted
    assert not r.isError()
    r = link.client.write_register(40, 1, device_id=1)
    assert r.isError() and r.exception_code == 2


def test_no_answer_is_a_lost_link_and_the_link_refuses_further_requests(stepped):
    plc, link = stepped
    link.opt.__dict__["timeout_s"] = 0.2  # frozen model: tests only
    plc.inject("no_answer")
    t0 = time.monotonic()
    with pytest.raises(LinkLost):
        link.read_point("valve_open", F.valve_open)
    assert time.monotonic() - t0 < 5.0
    plc.clear("no_answer")
    with pytest.raises(LinkLost):  # declared lost: no silent reconnect
        link.read_point("valve_open", F.valve_open)
    link.connect()  # explicitly, between runs
    assert link.read_point("valve_open", F.valve_open) is False


def test_dropped_connection_is_a_lost_link(stepped):
    plc, link = stepped
    assert link.read_point("valve_open", F.valve_open) is False  # the server has the connection
    plc.inject("drop_connection")
    time.sleep(0.05)
    with pytest.raises(LinkLost):
        link.read_point("valve_open", F.valve_open)


def test_slow_answers_arrive_late(stepped):
    plc, link = stepped
    plc.inject("slow_answers", delay_s=0.1)
    t0 = time.perf_counter()
    link.read_point("valve_open", F.valve_open)
    assert time.perf_counter() - t0 >= 0.1


@pytest.mark.parametrize(
    ("kind", "params", "check"),
    [
        ("estop", {}, lambda link: link.read_point("e", F.estop_chain_closed) is False),
        ("door_open", {}, lambda link: link.read_point("d", F.door_closed) is False),
        (
            "pressure_drop",
            {"pressure_bar": 0.5},
            lambda link: link.read_point("p", F.paint_pressure)[0] < 100,
        ),
    ],
)
def test_cell_inputs_faults_show_on_the_wire(stepped, kind, params, check):
    plc, link = stepped
    plc.inject(kind, **params)
    for k in range(200):
        _beat(link, k)
        plc.advance_to(k * 0.004)
    assert check(link)


def test_valve_stuck_closed_never_reports_open(stepped):
    plc, link = stepped
    plc.inject("valve_stuck_closed")
    link.write_point("valve_open", C.valve_open, True)
    for k in range(80):
        _beat(link, k)
        plc.advance_to(k * 0.004)
    assert link.read_point("v", F.valve_open) is False and not plc.valve_flowing()


def test_valve_stuck_open_makes_the_plc_shut_the_paint_supply(stepped):
    """The needle does not close: the PLC's position monitor (delay + 0.1 s) reports fault 2
    and shuts the paint supply upstream, so no paint flows whatever the needle does."""
    plc, link = stepped
    link.write_point("valve_open", C.valve_open, True)
    for k in range(30):
        _beat(link, k)
        plc.advance_to(k * 0.004)
    assert plc.valve_flowing()
    plc.inject("valve_stuck_open")
    link.write_point("valve_open", C.valve_open, False)
    t_close = 29 * 0.004
    for k in range(30, 50):  # within close delay + margin: still flowing
        _beat(link, k)
        plc.advance_to(k * 0.004)
    assert plc.valve_flowing() and plc.program.valve.flowing
    for k in range(50, 80):
        _beat(link, k)
        plc.advance_to(k * 0.004)
    assert link.read_point("v", F.valve_open) is False and link.read_point("f", F.fault_code) == [2]
    assert plc.program.valve.flowing  # the needle is still stuck open
    stopped_at = plc.program.valve_events[-1][0]
    assert stopped_at - t_close == pytest.approx(0.04 + 0.1, abs=0.0041)


def test_configured_faults_fire_at_their_time_after_arming():
    opt = PlcSimOptions(faults=[{"kind": "estop", "at_s": 0.1}])
    with SimulatedPlc(MAP, opt, clock="external") as plc:
        plc.advance_to(1.0)
        plc.arm_faults()
        plc.advance_to(1.09)
        assert not plc.program.estop_pressed
        plc.advance_to(1.1)
        assert plc.program.estop_pressed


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
    opt = PlcSimOptions(tls_cert=str(cert), tls_key=str(key))
    with SimulatedPlc(MAP, opt) as plc:
        host, port = plc.address
        tls = LinkOptions(transport="tls", host=host, port=port, tls={"ca_file": str(cert)})
        link = Link(tls, MAP)
        link.connect()
        assert link.read_point("paint_pressure", F.paint_pressure) == [300]
        link.close()
        wrong = LinkOptions(transport="tls", host=host, port=port, tls={"ca_file": str(other)})
        with pytest.raises(LinkLost, match="cannot connect"):
            Link(wrong, MAP).connect()


def test_rtu_without_a_serial_port_is_a_one_line_connect_error():
    opt = LinkOptions(transport="rtu", serial={"port": "/dev/does-not-exist"})
    with pytest.raises(LinkLost) as info:
        Link(opt, MAP).connect()
    assert "cannot connect to /dev/does-not-exist (RTU, device 1)" in str(info.value)
    assert "\n" not in str(info.value)
    with pytest.raises(ValueError, match="transport rtu needs serial"):
        LinkOptions(transport="rtu")
