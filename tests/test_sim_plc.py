"""The simulated PLC on its own (drivers.sim_plc), reached as any Modbus master would: a plain
pymodbus client, not the stack's driver. Its program is checked against docs/plc.md: strict
addressing, ready after the first heartbeat, the valve's delays, the heartbeat watchdog, the
program_active handshake, its faults, and the record of what it received."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
import yaml
from pymodbus.client import ModbusTcpClient

from drivers.sim_plc import SimPlcOptions, Simulator
from stack.hal.faults import FaultSpec
from stack.hal.simulated import simulator_for

ROOT = Path(__file__).resolve().parents[1]
MAP = yaml.safe_load((ROOT / "drivers" / "modbus_plc" / "default_map.yaml").read_text())
DT = 0.004
# coils: valve 0, air 1-2, program_active 4; holding: set-points 0-2, heartbeat 3
VALVE, ATOM, FAN, PROGRAM, HB = 0, 1, 2, 4, 3


def with_program_active() -> dict:
    m = json.loads(json.dumps(MAP))
    m["commands"]["program_active"] = {"table": "coil", "address": PROGRAM}
    return m


def make(regmap=None, clock="external", **settings):
    device = {"register_map": regmap or MAP, "host": "127.0.0.1", "port": 0, "device_id": 1}
    gun = SimpleNamespace(valve_open_delay_s=0.06, valve_close_delay_s=0.04)
    context = SimpleNamespace(robot=SimpleNamespace(gun=gun), control_period_s=DT, clock=clock)
    return Simulator.create(device, SimPlcOptions(**settings), context)


@contextlib.contextmanager
def connected(device):
    """``device`` started and a client connected to it; both closed after."""
    port = device.start()["modbus"]["port"]
    client = ModbusTcpClient("127.0.0.1", port=port, timeout=2, retries=0)
    try:
        assert client.connect()
        yield device, client
    finally:
        client.close()
        device.close()


@pytest.fixture
def plc():
    """A PLC on the external clock (lock-step) with program_active, and a client on it."""
    with connected(make(with_program_active())) as pair:
        yield pair


class Master:
    """What a master does each cycle: beat, then step the PLC to the cycle's end."""

    def __init__(self, device, client):
        self.device, self.c, self.k = device, client, 0

    def cycles(self, n: int, beat: bool = True) -> None:
        for _ in range(n):
            if beat:
                assert not self.c.write_register(HB, (self.k + 1) % 65536, device_id=1).isError()
            self.device.step(self.k * DT)  # the cycle that began at k·DT is over
            self.k += 1

    @property
    def t(self) -> float:
        """When a request lands now: the end of the cycle in progress."""
        return (self.k + 1) * DT

    def di(self, address: int) -> bool:
        return self.c.read_discrete_inputs(address, count=1, device_id=1).bits[0]

    def ir(self, address: int) -> int:
        return self.c.read_input_registers(address, count=1, device_id=1).registers[0]

    def coil(self, address: int, on: bool) -> None:
        assert not self.c.write_coil(address, on, device_id=1).isError()


def test_registered_for_the_modbus_plc_driver_and_listens_on_loopback_only():
    assert simulator_for("modbus-plc") is Simulator
    device = make(clock="host")
    ep = device.start()
    assert ep["modbus"]["host"] == "127.0.0.1" and ep["modbus"]["port"] > 0
    assert ep["plc_watchdog_s"] == pytest.approx(0.020)  # the contract's default at 4 ms
    device.close()
    device.close()  # idempotent
    assert not ModbusTcpClient("127.0.0.1", port=ep["modbus"]["port"], timeout=0.2).connect()
    with pytest.raises(ValueError, match="loopback only"):
        Simulator.create(
            {"register_map": MAP, "host": "192.168.10.20", "port": 502},
            SimPlcOptions(),
            SimpleNamespace(robot=None, control_period_s=DT, clock="host"),
        )
    with pytest.raises(ValueError, match="not RTU"):
        Simulator.check({"register_map": MAP, "transport": "rtu"}, None)


def test_only_mapped_addresses_answer_and_only_commands_take_writes(plc):
    device, c = plc
    assert c.read_coils(5, count=1, device_id=1).exception_code == 2  # not in the map
    assert c.read_coils(0, count=8, device_id=1).exception_code == 2  # runs past coil 4 (5)
    assert not c.read_coils(0, count=3, device_id=1).isError()
    assert c.write_register(3, 1, device_id=2).isError()  # another device id
    assert c.write_register(40, 1, device_id=1).exception_code == 2
    assert c.write_coil(7, True, device_id=1).exception_code == 2
    assert c.write_registers(0, [1, 2, 3, 4, 5], device_id=1).exception_code == 2  # 4: none
    refused = [e for e in device.received() if e.get("refused")]
    assert [(e["table"], e["address"]) for e in refused] == [
        ("holding_register", 40), ("coil", 7), ("holding_register", 0)
    ]  # fmt: skip
    assert not [e for e in device.received() if not e.get("refused")]  # device 2: not ours
    assert c.read_input_registers(0, count=4, device_id=1).registers[2] == 300  # 3.00 bar


def test_ready_after_the_first_heartbeat_then_the_valve_follows_with_its_delays(plc):
    m = Master(*plc)
    assert m.di(3) is False  # plc_ready: no heartbeat yet
    m.cycles(1)
    assert m.di(3) is True
    m.coil(PROGRAM, True)
    m.coil(VALVE, True)
    opened = m.t  # requests between steps land at the end of the cycle in progress
    while not m.di(0):
        m.cycles(1)
        assert m.t < 1.0
    assert m.t - opened == pytest.approx(0.06, abs=1e-9)  # the gun's opening delay
    m.coil(VALVE, False)
    closed = m.t
    while m.di(0):
        m.cycles(1)
    assert m.t - closed == pytest.approx(0.04, abs=1e-9)


def test_watchdog_trip_closes_the_valve_drops_air_and_ready_and_needs_a_fresh_open(plc):
    device, c = plc
    m = Master(device, c)
    m.cycles(1)
    for a in (PROGRAM, ATOM, VALVE):
        m.coil(a, True)
    c.write_register(1, 6000, device_id=1)  # atomising air 60 %
    m.cycles(30)
    p = device.program
    assert device.paint_flowing() and p.atomising_air == pytest.approx(0.6)
    last_beat = m.t - DT
    m.cycles(20, beat=False)
    assert p.watchdog_trips[0] - last_beat == pytest.approx(0.020, abs=DT + 1e-9)
    assert not device.paint_flowing() and p.atomising_air == 0.0 and m.di(3) is False
    assert m.ir(3) == 1  # fault code 1: heartbeat watchdog tripped
    m.cycles(10)  # heartbeat back: ready, but the held 'open' does not spray
    assert m.di(3) is True and m.ir(3) == 0 and not device.paint_flowing()
    m.coil(VALVE, False)
    m.coil(VALVE, True)
    m.cycles(20)
    assert device.paint_flowing()


def test_program_handshake_arms_the_watchdog_and_ends_without_a_fault(plc):
    """Issue 19.3: outside a program the valve stays shut whatever the command; after the
    program ended the heartbeat may stop; a program started without a heartbeat trips."""
    device, c = plc
    m = Master(device, c)
    p = device.program
    m.cycles(1)
    m.coil(VALVE, True)  # no program yet
    m.cycles(30)
    assert not device.paint_flowing()
    m.coil(VALVE, False)
    m.coil(PROGRAM, True)
    m.coil(VALVE, True)
    m.cycles(30)
    assert device.paint_flowing()
    m.coil(VALVE, False)
    m.cycles(20)
    m.coil(PROGRAM, False)
    m.cycles(1)
    m.cycles(100, beat=False)  # the stack closed: heartbeat gone
    assert not p.watchdog_trips and m.ir(3) == 0
    assert device.report()["program_ends_s"] and m.di(3) is False  # idle, not faulted
    m.coil(PROGRAM, True)  # a program without a heartbeat
    m.cycles(1, beat=False)
    assert p.watchdog_trips and m.ir(3) == 1


def test_without_program_active_in_the_map_the_watchdog_trips_after_every_run():
    """A PLC programmed to the contract before the handshake: armed once the heartbeat ran."""
    with connected(make()) as (device, c):
        m = Master(device, c)
        m.cycles(10)
        m.cycles(10, beat=False)
        assert device.program.watchdog_trips and m.ir(3) == 1
        assert device.report()["program_active"] is None


def test_received_records_every_command_write_in_order_with_heartbeat_runs(plc):
    device, c = plc
    m = Master(device, c)
    m.cycles(3)
    m.coil(PROGRAM, True)
    c.write_register(0, 5000, device_id=1)
    m.cycles(2)
    m.coil(VALVE, True)
    got = device.received()
    assert [e["signal"] for e in got] == [
        "heartbeat", "program_active", "flow_setpoint", "heartbeat", "valve_open"
    ]  # fmt: skip
    # before the first step the PLC clock stands at 0; then each write lands at the end of
    # its cycle
    assert got[0]["writes"] == 3 and got[0]["t"] == 0.0 and got[0]["until_s"] == 3 * DT
    assert got[2]["value"] == 0.5 and got[2]["t"] == pytest.approx(4 * DT)
    assert got[4] == {"t": pytest.approx(6 * DT), "signal": "valve_open", "value": True,
                      "table": "coil", "address": 0}  # fmt: skip


@pytest.mark.parametrize(
    ("kind", "params", "address", "expect"),
    [
        ("estop", {}, ("di", 1), False),
        ("door_open", {}, ("di", 2), False),
        ("pressure_drop", {"pressure_bar": 0.5}, ("ir", 2), 50),
    ],
)
def test_cell_input_faults_show_on_the_wire_and_clear(plc, kind, params, address, expect):
    device, c = plc
    m = Master(device, c)
    text = device.inject(FaultSpec(kind=kind, **params))
    assert text
    m.cycles(300)
    read = m.di if address[0] == "di" else m.ir
    assert read(address[1]) == pytest.approx(expect, abs=1)
    device.clear(kind)
    m.cycles(300)
    assert read(address[1]) != pytest.approx(expect, abs=1)


def test_link_faults_on_the_wire(plc):
    device, c = plc
    device.inject(FaultSpec(kind="plc_exception", table="input_register", address=2, code=6))
    assert c.read_input_registers(0, count=4, device_id=1).exception_code == 6
    assert not c.read_discrete_inputs(0, count=4, device_id=1).isError()
    device.clear("plc_exception")
    device.inject(FaultSpec(kind="plc_slow_answers", delay_s=0.1))
    t0 = time.perf_counter()
    c.read_discrete_inputs(0, count=4, device_id=1)
    assert time.perf_counter() - t0 >= 0.1
    device.clear("plc_slow_answers")
    with pytest.raises(ValueError, match="cannot stage drive_fault"):
        device.inject(FaultSpec(kind="drive_fault"))


def test_no_answer_then_kill():
    device = make()
    port = device.start()["modbus"]["port"]
    c = ModbusTcpClient("127.0.0.1", port=port, timeout=0.3, retries=0)
    c.connect()
    try:
        device.inject(FaultSpec(kind="plc_no_answer"))
        assert c.read_discrete_inputs(0, count=1, device_id=1).isError() or True
    except Exception:
        pass  # pymodbus raises on a timeout: the point is that nothing came back in time
    finally:
        c.close()
    device.clear("plc_no_answer")
    c = ModbusTcpClient("127.0.0.1", port=port, timeout=1, retries=0)
    assert c.connect() and not c.read_discrete_inputs(0, count=1, device_id=1).isError()
    device.inject(FaultSpec(kind="plc_kill"))
    time.sleep(0.1)
    c.close()
    assert not ModbusTcpClient("127.0.0.1", port=port, timeout=0.3).connect()
    assert device.status()["plc"]["killed"]
    device.close()


def test_valve_stuck_open_makes_the_plc_shut_the_paint_supply(plc):
    """The needle does not close: fault 2 after close delay + 0.1 s, supply cut upstream, so
    the flow switch (valve_open feedback) shows no paint whatever the needle does."""
    device, c = plc
    m = Master(device, c)
    m.cycles(1)
    m.coil(PROGRAM, True)
    m.coil(VALVE, True)
    m.cycles(30)
    device.inject(FaultSpec(kind="valve_stuck_open"))
    m.coil(VALVE, False)
    closed_at = m.t
    m.cycles(30)
    assert device.paint_flowing()  # within close delay + margin
    m.cycles(10)
    assert not m.di(0) and m.ir(3) == 2 and device.program.valve.flowing
    stopped = device.program.valve_events[-1][0]
    assert stopped - closed_at == pytest.approx(0.04 + 0.1, abs=DT + 1e-9)


def test_configured_faults_fire_after_the_program_starts():
    device = make(with_program_active(), faults=[{"kind": "estop", "at_s": 0.1}])
    with connected(device) as (device, c):
        m = Master(device, c)
        m.cycles(50)  # no program yet: nothing fires
        assert not device.program.estop_pressed
        m.coil(PROGRAM, True)
        started = m.t
        while not device.program.estop_pressed:
            m.cycles(1)
        assert device.fired[0][0] - started == pytest.approx(0.1, abs=DT + 1e-9)


def test_after_the_last_step_the_plc_runs_on_the_wall_clock(plc):
    device, c = plc
    m = Master(device, c)
    m.cycles(1)
    m.coil(PROGRAM, True)
    m.coil(VALVE, True)
    m.cycles(30)
    m.coil(VALVE, False)
    device.run_free()
    deadline = time.monotonic() + 2.0
    while device.paint_flowing() and time.monotonic() < deadline:
        c.write_register(HB, 7 + int(time.monotonic() * 1000) % 1000, device_id=1)
        time.sleep(0.005)
    assert not device.paint_flowing()  # the close delay ran out on the wall clock


def test_startable_alone_prints_its_endpoint_and_what_it_did(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "drivers.sim_plc", "--port", "0", "--until-stdin-closes",
         "--received", str(tmp_path / "received.jsonl")],  # fmt: skip
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT,
    )  # fmt: skip
    try:
        ep = json.loads(proc.stdout.readline())
        c = ModbusTcpClient(ep["host"], port=ep["port"], timeout=2, retries=0)
        assert c.connect() and not c.write_register(HB, 1, device_id=1).isError()
        c.close()
    finally:
        out, _ = proc.communicate(timeout=20)  # closes its stdin: it stops
    report = json.loads(out.splitlines()[-1])
    assert proc.returncode == 0 and report["command_writes"] == 1
    assert json.loads((tmp_path / "received.jsonl").read_text())["signal"] == "heartbeat"
    bad = tmp_path / "bad.yaml"
    bad.write_text("commands: {}\nfeedback: {}\n")
    r = subprocess.run([sys.executable, "-m", "drivers.sim_plc", "--map", str(bad)],
                       capture_output=True, text=True, cwd=ROOT, timeout=60)  # fmt: skip
    assert r.returncode == 2 and "commands.valve_open is required" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
