"""A simulated paint-supply PLC behind a real pymodbus Modbus/TCP server on loopback.

The server is pymodbus' asyncio ``ModbusTcpServer`` (a ``SimDevice`` per the register map,
an ``action`` hook that ties requests to the PLC program below), on 127.0.0.1 and an
ephemeral port, in its own thread and event loop. :class:`PlcProgram` is what the PLC runs
and the process it drives: the spray valve (opening / closing delays, same model as the
Drake cell's), paint flow and pressure following their set-points through first-order lags,
the E-stop chain and booth door, and the **heartbeat watchdog** docs/plc.md requires of a
real PLC program: when the heartbeat register stops changing for ``watchdog_s`` the valve
solenoid is de-energised, atomising / fan air dropped and ``plc_ready`` dropped; the valve
stays shut until the stack commands it closed and open again.

Clock: free-running (a scan every ``scan_period_s`` of host time, plus one on every request)
or lock-step (``clock="external"``: the owner calls :meth:`SimulatedPlc.advance_to` with the
simulated time, so valve delays and the watchdog run on the same clock as a simulated arm).

Faults (config: ``faults: [{kind: ..., at_s: ...}]``, times on the PLC clock after
:meth:`SimulatedPlc.arm_faults`; or at once from Python with :meth:`SimulatedPlc.inject`):
``no_answer`` (requests are read and never answered), ``drop_connection`` (open connections
are closed), ``slow_answers`` (each answer ``delay_s`` late), ``exception`` (requests touching
``table``/``address`` get exception ``code``), ``valve_stuck_closed``, ``valve_stuck_open``,
``pressure_drop`` (supply pressure falls to ``pressure_bar``), ``estop``, ``door_open``,
``kill`` (the Modbus server dies: listener and connections closed; the PLC program runs on).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import ssl
import threading
import time
from dataclasses import dataclass, field
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field
from pymodbus.constants import ExcCodes
from pymodbus.server import ModbusTcpServer, ModbusTlsServer
from pymodbus.simulator import DataType, SimData, SimDevice

from stack.sim.devices import ValveModel

from .regmap import BIT_TABLES, Point, RegisterMap, Table

log = logging.getLogger(__name__)

#: PLC fault codes of the simulated program (docs/plc.md)
FAULT_CODES = {0: "no fault", 1: "heartbeat watchdog tripped", 2: "valve position disagrees"}

_TABLES = ("coil", "discrete_input", "holding_register", "input_register")
_TABLE_OF_FC = {1: "coil", 5: "coil", 15: "coil", 2: "discrete_input", 4: "input_register"}
_TABLE_OF_FC.update({fc: "holding_register" for fc in (3, 6, 16, 22, 23)})

FaultKind = Literal[
    "no_answer",
    "drop_connection",
    "slow_answers",
    "exception",
    "valve_stuck_closed",
    "valve_stuck_open",
    "pressure_drop",
    "estop",
    "door_open",
    "kill",
]


class PlcFault(BaseModel):
    """One injected fault, from ``at_s`` (PLC clock after the run starts) on."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    kind: FaultKind
    at_s: float = Field(0.0, ge=0)
    delay_s: float = Field(0.05, gt=0, le=60)  # slow_answers
    table: Table = "input_register"  # exception
    address: int = Field(0, ge=0, le=65535)  # exception
    code: Literal[1, 2, 3, 4, 5, 6, 8, 10, 11] = 4  # exception: 4 = server device failure
    pressure_bar: float = Field(0.0, ge=0)  # pressure_drop


class PlcSimOptions(BaseModel):
    """How the simulated PLC and its process behave (all seconds / bar / fractions)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    valve_open_delay_s: float | None = Field(None, ge=0, le=5)  # None: the gun's
    valve_close_delay_s: float | None = Field(None, ge=0, le=5)
    flow_time_constant_s: float = Field(0.05, gt=0, le=10)
    pressure_nominal_bar: float = Field(3.0, gt=0, le=400)
    pressure_time_constant_s: float = Field(0.1, gt=0, le=10)
    # None: 3 control periods, at least 20 ms
    watchdog_s: float | None = Field(None, ge=0.005, le=10)
    scan_period_s: float = Field(0.001, ge=1e-4, le=0.1)
    tls_cert: str | None = None  # serve Modbus/TCP over TLS with this certificate + key
    tls_key: str | None = None
    faults: list[PlcFault] = []


def watchdog_time_s(control_period_s: float, configured: float | None = None) -> float:
    """The heartbeat watchdog: as configured, else 3 control periods and at least 20 ms."""
    return configured if configured is not None else max(3 * control_period_s, 0.020)


class PlcValve(ValveModel):
    """The Drake cell's valve model plus a needle that can stick open."""

    stuck_open: bool = False

    def update(self, t: float) -> None:
        was = self.flowing
        super().update(t)
        if self.stuck_open and was and not self.flowing:
            self.flowing = True


@dataclass
class PlcProgram:
    """The PLC's logic and process, evaluated at scan times ``t`` (s, PLC clock)."""

    register_map: RegisterMap
    valve: PlcValve
    watchdog_s: float
    flow_tau_s: float = 0.05
    pressure_nominal_bar: float = 3.0
    pressure_tau_s: float = 0.1
    image: dict[str, dict[int, int | bool]] = field(default_factory=dict)
    estop_pressed: bool = False
    door_closed: bool = True
    supply_bar: float | None = None  # None: nominal
    t: float = 0.0
    flow: float = 0.0
    pressure_bar: float = 0.0
    ready: bool = False
    fault_code: int = 0
    atomising_air: bool = False
    fan_air: bool = False
    _hb: int | None = None
    _hb_t: float | None = None
    _tripped: bool = False
    _await_close: bool = False  # after a trip the valve needs a close command first
    _last_valve_cmd: bool = False
    _trips: list[float] = field(default_factory=list)
    valve_events: list[tuple[float, bool]] = field(default_factory=list)  # (t, flowing)
    monitor_margin_s: float = 0.1  # needle not where it is driven after delay + this: fault 2
    supply_cut: bool = False  # the paint shut-off upstream of the gun (fault 2 closes it)

    def __post_init__(self) -> None:
        self.supply_bar = None
        self.pressure_bar = self.pressure_nominal_bar
        for p in self.register_map.points().values():
            table = self.image.setdefault(p.table, {})
            for a in p.span:
                table[a] = False if p.table in BIT_TABLES else 0
        self._hb = 0  # the heartbeat must change from its power-up value before 'ready'
        self._publish()

    # ------------------------------------------------------------------ image access
    def _get(self, p: Point | None, default=None):
        if p is None:
            return default
        t = self.image[p.table]
        return p.decode(t[p.address] if p.type == "bool" else [t[a] for a in p.span])

    def _put(self, p: Point | None, value) -> None:
        if p is None:
            return
        raw = p.encode(value)
        t = self.image[p.table]
        if p.type == "bool":
            t[p.address] = raw
        else:
            for a, r in zip(p.span, raw, strict=True):
                t[a] = r

    def write(self, table: str, address: int, values: list) -> None:
        image = self.image[table]
        for i, v in enumerate(values):
            image[address + i] = bool(v) if table in BIT_TABLES else int(v)

    # ------------------------------------------------------------------ the scan
    def scan(self, t: float) -> None:
        """One PLC scan at time ``t`` (never goes back in time)."""
        t = max(t, self.t)
        dt, self.t = t - self.t, t
        cmd = self.register_map.commands
        hb = int(self._get(cmd.heartbeat))
        if hb != self._hb:
            self._hb, self._hb_t = hb, t
        alive = self._hb_t is not None and t - self._hb_t <= self.watchdog_s
        if self._hb_t is not None and not alive and not self._tripped:
            self._tripped = True
            self._trips.append(t)
            log.warning("simulated PLC: heartbeat stopped, watchdog trips at %.3f s", t)
        if alive and self._tripped:
            self._tripped, self._await_close = False, True
        want_open = bool(self._get(cmd.valve_open))
        if not want_open:
            self._await_close = False
        self.ready = alive and not self._tripped
        energise = self.ready and not self._await_close and not self.estop_pressed
        energise = energise and self.door_closed
        self.valve.set_power(energise, t)
        if want_open != self._last_valve_cmd:
            self.valve.command(want_open, t)
            self._last_valve_cmd = want_open
        self.note_valve(t)
        air = energise  # atomising / fan air only while the PLC may spray
        setpoint = self._get(cmd.flow_setpoint, 1.0) if self.paint_flowing else 0.0
        self.flow += (setpoint - self.flow) * (1 - math.exp(-dt / self.flow_tau_s))
        supply = self.pressure_nominal_bar if self.supply_bar is None else self.supply_bar
        self.pressure_bar += (supply - self.pressure_bar) * (
            1 - math.exp(-dt / self.pressure_tau_s)
        )
        self.fault_code = 1 if self._tripped else 2 if self.supply_cut else 0
        self.atomising_air = air and bool(self._get(cmd.atomising_air_on, True))
        self.fan_air = air and bool(self._get(cmd.fan_air_on, True))
        self._publish()

    def note_valve(self, t: float) -> None:
        """Advance the needle to ``t`` and log a change of the real valve state."""
        v = self.valve
        v.update(t)
        delay = v.open_delay_s if v._target else v.close_delay_s
        if v.flowing != v._target and t - v._since_s > delay + self.monitor_margin_s + 1e-9:
            if not self.supply_cut:
                log.warning("simulated PLC: valve position disagrees, paint supply shut off")
            self.supply_cut = True  # a needle that does not follow: no paint reaches it
        flowing = self.paint_flowing
        if (self.valve_events[-1][1] if self.valve_events else False) != flowing:
            self.valve_events.append((t, flowing))

    @property
    def paint_flowing(self) -> bool:
        """Paint really leaves the gun: needle open and supply not shut off."""
        return self.valve.flowing and not self.supply_cut

    def _publish(self) -> None:
        fb = self.register_map.feedback
        self._put(fb.valve_open, self.paint_flowing)
        self._put(fb.estop_chain_closed, not self.estop_pressed)
        self._put(fb.door_closed, self.door_closed)
        self._put(fb.plc_ready, self.ready)
        self._put(fb.paint_pressure, min(max(self.pressure_bar, 0.0), 600.0))
        self._put(fb.flow, max(self.flow, 0.0))
        self._put(fb.fault_code, self.fault_code)

    @property
    def watchdog_trips(self) -> list[float]:
        """PLC times at which the heartbeat watchdog tripped."""
        return list(self._trips)


class SimulatedPlc:
    """The simulated PLC: :class:`PlcProgram` behind a pymodbus TCP server on loopback.

    ``start()`` returns ``(host, port)``; ``stop()`` shuts the server and its thread down
    cleanly (idempotent). ``clock="host"`` scans on ``time.monotonic``; ``clock="external"``
    scans only at :meth:`advance_to` and on requests (at the last time given).
    """

    def __init__(
        self,
        register_map: RegisterMap,
        options: PlcSimOptions | None = None,
        control_period_s: float = 0.004,
        device_id: int = 1,
        gun_open_delay_s: float = 0.06,
        gun_close_delay_s: float = 0.04,
        clock: Literal["host", "external"] = "host",
        listen: tuple[str, int] = ("127.0.0.1", 0),
    ):
        self.options = opt = options or PlcSimOptions()
        self.listen = (str(listen[0]), int(listen[1]))  # (host, port); port 0: ephemeral
        self.register_map = register_map
        self.device_id = device_id
        self.clock = clock
        valve = PlcValve(
            open_delay_s=gun_open_delay_s
            if opt.valve_open_delay_s is None
            else opt.valve_open_delay_s,
            close_delay_s=gun_close_delay_s
            if opt.valve_close_delay_s is None
            else opt.valve_close_delay_s,
            monitor_margin_s=None,  # the stack judges the feedback, not the PLC
        )
        self.watchdog_s = watchdog_time_s(control_period_s, opt.watchdog_s)
        self.program = PlcProgram(
            register_map,
            valve,
            self.watchdog_s,
            opt.flow_time_constant_s,
            opt.pressure_nominal_bar,
            opt.pressure_time_constant_s,
        )
        self.lock = threading.RLock()
        self.requests = 0
        self._t0 = time.monotonic()
        self._ext_t = 0.0
        self._pending: list[PlcFault] = []
        self._active: dict[str, PlcFault] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._server: ModbusTcpServer | None = None
        self._stop: asyncio.Event | None = None
        self._hang: asyncio.Event | None = None
        self.address: tuple[str, int] | None = None
        self.killed = False
        self.fired: list[tuple[float, str]] = []  # (PLC time, kind) of each applied fault

    # ------------------------------------------------------------------ clock
    def now(self) -> float:
        if self.clock == "external":
            return self._ext_t
        return time.monotonic() - self._t0

    def advance_to(self, t: float) -> None:
        """Lock-step: the PLC clock is at ``t``; pending faults fire, then one scan."""
        with self.lock:
            self._ext_t = max(self._ext_t, float(t))
            self._scan()

    def _scan(self) -> None:
        t = self.now()
        while self._pending and self._pending[0].at_s <= t + 1e-12:
            self._apply(self._pending.pop(0))
        self.program.scan(t)

    # ------------------------------------------------------------------ faults
    def arm_faults(self, faults: list[PlcFault] | None = None) -> None:
        """Schedule the configured faults (``at_s`` after now on the PLC clock)."""
        now = self.now()
        with self.lock:
            todo = self.options.faults if faults is None else faults
            shifted = [f.model_copy(update={"at_s": now + f.at_s}) for f in todo]
            self._pending = sorted(self._pending + shifted, key=lambda f: f.at_s)

    def inject(self, kind: FaultKind, **params) -> None:
        """Inject a fault now (same parameters as the config's ``faults`` entries)."""
        fault = PlcFault(kind=kind, **params)
        with self.lock:
            self._apply(fault)

    def clear(self, kind: FaultKind) -> None:
        """Undo a fault where that means something (not ``kill`` / ``drop_connection``)."""
        p = self.program
        with self.lock:
            self._active.pop(kind, None)
            if kind == "no_answer" and self._hang is not None and self._loop is not None:
                self._loop.call_soon_threadsafe(self._hang.set)
            elif kind == "valve_stuck_closed":
                p.valve.stuck_closed = False
            elif kind == "valve_stuck_open":
                p.valve.stuck_open = False
            elif kind == "pressure_drop":
                p.supply_bar = None
            elif kind == "estop":
                p.estop_pressed = False
            elif kind == "door_open":
                p.door_closed = True

    def _apply(self, f: PlcFault) -> None:
        p = self.program
        self.fired.append((self.now(), f.kind))
        log.warning("simulated PLC: fault %s at %.3f s", f.kind, self.now())
        if f.kind in ("no_answer", "slow_answers", "exception"):
            self._active[f.kind] = f
            if f.kind == "no_answer" and self._loop is not None:
                self._loop.call_soon_threadsafe(self._new_hang)
        elif f.kind == "drop_connection":
            self._call(self._drop_connections)
        elif f.kind == "kill":
            self.killed = True
            self._call(self._kill)
        elif f.kind == "valve_stuck_closed":
            p.valve.stuck_closed = True
        elif f.kind == "valve_stuck_open":
            p.valve.stuck_open = True
        elif f.kind == "pressure_drop":
            p.supply_bar = f.pressure_bar
        elif f.kind == "estop":
            p.estop_pressed = True
        elif f.kind == "door_open":
            p.door_closed = False

    def kill(self) -> None:
        """The Modbus server dies mid-run (the PLC program keeps scanning)."""
        self.inject("kill")

    def _call(self, fn) -> None:
        if self._loop is not None and self._loop.is_running():
            self._loop.call_soon_threadsafe(fn)

    def _new_hang(self) -> None:
        self._hang = asyncio.Event()

    def _drop_connections(self) -> None:
        server = self._server
        if server is None:
            return
        for conn in list(server.active_connections.values()):
            with contextlib.suppress(Exception):
                conn.transport.abort()

    def _kill(self) -> None:
        server = self._server
        if server is None:
            return
        with contextlib.suppress(Exception):
            server.transport.close()  # stop listening
        self._drop_connections()

    # ------------------------------------------------------------------ state for tests / sims
    def valve_flowing(self, t: float | None = None) -> bool:
        """The valve's real state (paint flowing), at PLC time ``t`` if given (lock-step: a
        simulated arm asks at the end of its step; no command changes it before its delay)."""
        with self.lock:
            if t is not None:
                self.program.note_valve(max(t, self.program.t))
            return self.program.paint_flowing

    # ------------------------------------------------------------------ server
    def _device(self) -> SimDevice:
        tables: dict[str, list[SimData]] = {t: [] for t in _TABLES}
        commands = set()
        for name, p in self.register_map.points().items():
            if name.startswith("commands."):
                commands.update((p.table, a) for a in p.span)
        for table in _TABLES:
            addresses = sorted(self.program.image.get(table, {}))
            if table in BIT_TABLES:
                for reg in sorted({a // 16 for a in addresses}):
                    tables[table].append(SimData(reg, values=0, datatype=DataType.BITS))
            else:
                for a in addresses:
                    tables[table].append(
                        SimData(
                            a,
                            values=0,
                            datatype=DataType.REGISTERS,
                            readonly=(table, a) not in commands,
                        )
                    )
            if not tables[table]:  # pymodbus wants every table; an unmapped one answers
                tables[table].append(SimData(0, datatype=DataType.INVALID))  # "illegal address"
        return SimDevice(
            self.device_id,
            simdata=tuple(tables[t] for t in _TABLES),
            action=self._action,
        )

    async def _action(self, fc, start, address, count, registers, values):
        """pymodbus calls this for every valid request, before it reads / writes."""
        self.requests += 1
        table = _TABLE_OF_FC[fc]
        if "no_answer" in self._active:
            if self._hang is None:
                self._hang = asyncio.Event()
            await self._hang.wait()
        slow = self._active.get("slow_answers")
        if slow is not None:
            await asyncio.sleep(slow.delay_s)
        exc = self._active.get("exception")
        if exc is not None and exc.table == table:
            n = len(values) if values else count * (16 if table in BIT_TABLES else 1)
            if address <= exc.address < address + n:
                return ExcCodes(exc.code)
        with self.lock:
            if values:
                self.program.write(table, address, list(values))
            self._scan()
            image = self.program.image.get(table, {})
            if table in BIT_TABLES:
                for i in range(len(registers)):
                    base = (start + i) * 16
                    registers[i] = sum(1 << b for b in range(16) if image.get(base + b))
            else:
                for i in range(len(registers)):
                    registers[i] = int(image.get(start + i, 0))
        return None

    async def _scanner(self) -> None:
        """Host clock: a scan every ``scan_period_s``. External clock: scans come from
        :meth:`advance_to` and the requests only."""
        if self.clock == "external":
            await self._stop.wait()
            return
        while not self._stop.is_set():
            with self.lock:
                self._scan()
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._stop.wait(), self.options.scan_period_s)

    async def _main(self, started: threading.Event, errors: list) -> None:
        self._stop = asyncio.Event()
        try:
            if self.options.tls_cert:
                ctx = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
                ctx.load_cert_chain(self.options.tls_cert, self.options.tls_key)
                self._server = ModbusTlsServer(self._device(), address=self.listen, sslctx=ctx)
            else:
                self._server = ModbusTcpServer(self._device(), address=self.listen)
            await self._server.serve_forever(background=True)
            self.address = self._server.transport.sockets[0].getsockname()[:2]
        except Exception as exc:
            errors.append(exc)
            started.set()
            return
        started.set()
        try:
            await self._scanner()
        finally:
            with contextlib.suppress(Exception):
                if self._hang is not None:
                    self._hang.set()
                await self._server.shutdown()

    def start(self, timeout_s: float = 5.0) -> tuple[str, int]:
        """Start the server thread; returns ``(host, port)`` once it listens."""
        if self._thread is not None:
            return self.address
        started, errors = threading.Event(), []

        def run() -> None:
            loop = asyncio.new_event_loop()
            self._loop = loop
            try:
                loop.run_until_complete(self._main(started, errors))
            finally:
                with contextlib.suppress(Exception):
                    pending = asyncio.all_tasks(loop)
                    for task in pending:
                        task.cancel()
                    loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
                loop.close()

        self._thread = threading.Thread(target=run, name="simulated-plc", daemon=True)
        self._thread.start()
        if not started.wait(timeout_s) or errors:
            self.stop()
            why = errors[0] if errors else "timed out"
            raise RuntimeError(f"simulated PLC did not start: {why}")
        return self.address

    def stop(self) -> None:
        """Shut the server down and join its thread (idempotent)."""
        thread, self._thread = self._thread, None
        if thread is None:
            return
        if self._loop is not None and self._stop is not None:
            with contextlib.suppress(RuntimeError):
                self._loop.call_soon_threadsafe(self._stop.set)
        thread.join(5.0)

    def __enter__(self) -> SimulatedPlc:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
