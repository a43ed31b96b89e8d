"""The simulated PLC as a device on its port: :class:`~.program.PlcProgram` behind a real
pymodbus Modbus/TCP server (TLS optional) on loopback, its own fault injection, and a record
of every command write it received.

The server is pymodbus' asyncio ``ModbusTcpServer`` in its own thread and event loop; this
module is its datastore (``async_getValues`` / ``async_setValues`` per request), so the PLC
sees each request exactly as it came over the wire (function, address, count): a request
touching an address the map does not hold, or a write to anything but a command, is answered
with exception 2 (illegal data address), as docs/plc.md requires of a real PLC program.

Clock. ``host``: the PLC clock is the host's monotonic clock from :meth:`start`; the program
scans every ``scan_period_s`` and on every request. ``external`` (lock-step): the host calls
:meth:`step` ``(t)`` after each control cycle, ``t`` the time the cycle began (the lock-step
clock); the PLC scans at the cycle's end, and requests until the next step are served at the
end of the cycle then in progress (one period later), as the Drake valve takes a command at
the SYNC that ends its cycle: the film is the Drake-only film. Before the first step the PLC
clock stands at 0; :meth:`run_free` lets it run on from where it stands on the wall clock
(the end of a program, which nobody cycles).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import ssl
import threading
import time
from typing import Any, Literal

from pymodbus.constants import ExcCodes
from pymodbus.server import ModbusTcpServer, ModbusTlsServer
from pymodbus.simulator import DataType, SimData, SimDevice

from stack.hal.faults import FaultKind, FaultSpec
from stack.hal.valve import ValveModel

from .program import FAULT_CODES, PlcProgram
from .registers import BIT_TABLES, PlcMap

log = logging.getLogger(__name__)

#: Modbus function code -> table (reads 1-4, writes 5/6/15/16, 22/23 holding registers)
TABLE_OF_FUNCTION = {1: "coil", 5: "coil", 15: "coil", 2: "discrete_input", 4: "input_register"}
TABLE_OF_FUNCTION.update({fc: "holding_register" for fc in (3, 6, 16, 22, 23)})

#: the fault kinds the simulated PLC stages (stack.hal.faults)
PLC_FAULTS = frozenset(
    {
        FaultKind.PLC_NO_ANSWER,
        FaultKind.PLC_SLOW_ANSWERS,
        FaultKind.PLC_EXCEPTION,
        FaultKind.PLC_LINK_DROP,
        FaultKind.PLC_KILL,
        FaultKind.VALVE_STUCK_CLOSED,
        FaultKind.VALVE_STUCK_OPEN,
        FaultKind.PRESSURE_DROP,
        FaultKind.ESTOP,
        FaultKind.DOOR_OPEN,
    }
)


class SimulatedPlc:
    """A :class:`stack.hal.simulated.SimulatedDevice`: the paint-supply PLC on its port.

    ``faults`` fire at ``at_s`` after the program starts as the PLC sees it (``program_active``
    rising; in a map without it, the first heartbeat change); :meth:`inject` stages one now.
    """

    def __init__(
        self,
        plc_map: PlcMap,
        *,
        valve_open_delay_s: float,
        valve_close_delay_s: float,
        watchdog_s: float,
        control_period_s: float = 0.004,
        device_id: int = 1,
        listen: tuple[str, int] = ("127.0.0.1", 0),
        clock: Literal["host", "external"] = "host",
        scan_period_s: float = 0.001,
        flow_time_constant_s: float = 0.05,
        pressure_nominal_bar: float = 3.0,
        pressure_time_constant_s: float = 0.1,
        monitor_margin_s: float = 0.1,
        faults: list[FaultSpec] | None = None,
        tls: tuple[str, str] | None = None,
    ):
        if not _loopback(listen[0]):
            raise ValueError(f"the simulated PLC listens on loopback only, not {listen[0]}")
        self.map = plc_map
        self.device_id = int(device_id)
        self.listen = (str(listen[0]), int(listen[1]))
        self.clock = clock
        self.period_s = float(control_period_s)
        self.scan_period_s = float(scan_period_s)
        self.tls = tls
        self.watchdog_s = float(watchdog_s)
        valve = ValveModel(valve_open_delay_s, valve_close_delay_s, monitor_margin_s=None)
        self.program = PlcProgram(
            plc_map,
            valve,
            watchdog_s,
            flow_time_constant_s,
            pressure_nominal_bar,
            pressure_time_constant_s,
            monitor_margin_s,
        )
        self.lock = threading.RLock()
        self._planned = sorted(faults or [], key=lambda f: f.at_s)
        self._pending: list[tuple[float, FaultSpec]] = []
        self._link_faults: dict[FaultKind, FaultSpec] = {}
        self.fired: list[tuple[float, str]] = []  # (PLC time, kind) of each staged fault
        self._received: list[dict] = []
        self.requests = 0
        self.refused = 0
        self._t0 = time.monotonic()
        self._stepped: float | None = None
        self._free_since: tuple[float, float] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._server: ModbusTcpServer | None = None
        self._stop: asyncio.Event | None = None
        self._hang: asyncio.Event | None = None
        self.address: tuple[str, int] | None = None
        self.killed = False

    # ------------------------------------------------------------------ clock
    def now(self) -> float:
        """The PLC clock (s)."""
        if self.clock == "host":
            return time.monotonic() - self._t0
        if self._free_since is not None:  # lock-step over: on from the last step, wall clock
            base, since = self._free_since
            return base + time.monotonic() - since
        return 0.0 if self._stepped is None else self._stepped + self.period_s

    def step(self, t: float) -> None:
        """Lock-step: the control cycle that began at ``t`` (the host's lock-step clock) is
        over; one scan at its end, ``t`` + one period."""
        with self.lock:
            self._free_since = None
            end = float(t) + self.period_s
            self._stepped = end if self._stepped is None else max(self._stepped, end)
            self._scan(self._stepped)

    def run_free(self) -> None:
        """Lock-step: nobody steps any more (the end of the program); the PLC carries on on
        the wall clock from where it stands, until the next :meth:`step`."""
        with self.lock:
            if self.clock == "external" and self._free_since is None:
                self._free_since = (self.now(), time.monotonic())

    def _scan(self, t: float) -> None:
        p = self.program
        starts = len(p.program_starts)
        p.scan(t)
        if not self._pending and self._planned and self._program_started(starts):
            self._pending = [(t + f.at_s, f) for f in self._planned]
            self._planned = []
        while self._pending and self._pending[0][0] <= t + 1e-12:
            self._apply(self._pending.pop(0)[1], t)
            p.scan(t)

    def _program_started(self, starts_before: int) -> bool:
        p = self.program
        if self.map.command("program_active") is not None:
            return len(p.program_starts) > starts_before
        return p._hb_t is not None

    # ------------------------------------------------------------------ faults
    def inject(self, fault: FaultSpec) -> str:
        """Stage ``fault`` now; what was done."""
        if fault.kind not in PLC_FAULTS:
            names = ", ".join(sorted(k.value for k in PLC_FAULTS))
            raise ValueError(
                f"the simulated PLC cannot stage {fault.kind.value} (it stages {names})"
            )
        with self.lock:
            t = self.now()
            text = self._apply(fault, t)
            self.program.scan(t)
            return text

    def _apply(self, f: FaultSpec, t: float) -> str:
        p, k = self.program, f.kind
        self.fired.append((t, k.value))
        log.warning("simulated PLC: fault %s at %.3f s", k.value, t)
        if k in (FaultKind.PLC_NO_ANSWER, FaultKind.PLC_SLOW_ANSWERS, FaultKind.PLC_EXCEPTION):
            self._link_faults[k] = f
            if k is FaultKind.PLC_NO_ANSWER:
                self._call(self._new_hang)
                return "requests are read and never answered"
            if k is FaultKind.PLC_SLOW_ANSWERS:
                return f"every answer {f.delay_s * 1e3:.0f} ms late"
            return f"requests touching {f.table} {f.address} answered with exception {f.code}"
        if k is FaultKind.PLC_LINK_DROP:
            self._call(self._drop_connections)
            return "open connections closed"
        if k is FaultKind.PLC_KILL:
            self.killed = True
            self._call(self._kill)
            return "Modbus server stopped (the PLC program runs on)"
        if k is FaultKind.VALVE_STUCK_CLOSED:
            p.valve.stuck_closed = True
            return "valve needle stuck closed"
        if k is FaultKind.VALVE_STUCK_OPEN:
            p.valve.stuck_open = True
            return "valve needle stuck open"
        if k is FaultKind.PRESSURE_DROP:
            p.supply_bar = f.pressure_bar
            return f"paint supply pressure falls to {f.pressure_bar:g} bar"
        if k is FaultKind.ESTOP:
            p.estop_pressed = True
            return "E-stop chain opened"
        p.door_closed = False
        return "booth door opened"

    def clear(self, kind: FaultKind | str, joint: str | None = None) -> str:
        """Undo a fault a real PLC recovers from; what was done."""
        kind = FaultKind(kind)
        p = self.program
        with self.lock:
            if kind in self._link_faults:
                self._link_faults.pop(kind)
                if kind is FaultKind.PLC_NO_ANSWER:
                    self._call(self._release_hang)
                return f"{kind.value} cleared"
            if kind is FaultKind.VALVE_STUCK_CLOSED:
                p.valve.stuck_closed = False
            elif kind is FaultKind.VALVE_STUCK_OPEN:
                p.valve.stuck_open = False
            elif kind is FaultKind.PRESSURE_DROP:
                p.supply_bar = None
            elif kind is FaultKind.ESTOP:
                p.estop_pressed = False
            elif kind is FaultKind.DOOR_OPEN:
                p.door_closed = True
            else:
                raise ValueError(f"the simulated PLC cannot undo {kind.value}")
            p.scan(self.now())
            return f"{kind.value} cleared"

    # ------------------------------------------------------------------ what it saw, did
    def received(self) -> list[dict]:
        """Every command write in order: ``{"t", "signal", "value", "table", "address"}``
        (PLC time, engineering value); a run of heartbeat writes with no other write between
        is one entry (``t`` first, ``until_s`` last, ``writes``, ``value`` the last count);
        refused writes carry ``"refused": True``."""
        with self.lock:
            return [dict(e) for e in self._received]

    def signal(self, name: str):
        """The present value of a mapped signal, ``commands.x`` or ``feedback.y``."""
        with self.lock:
            s = self.map.signals.get(name)
            if s is None:
                raise KeyError(f"{name} is not in the register map")
            return self.program.get(s)

    def set_input(self, name: str, value) -> None:
        """Set a wired feedback input (the line's ``part_present``, ``cycle_start``,
        ``operator_reset``)."""
        with self.lock:
            self.program.set_input(name, value)

    def paint_flowing(self) -> bool:
        """Paint really flows at the gun now (stack.hal.simulated.SimulatedPaintFlow)."""
        return self.simulated_open(None)

    def set_line_inputs(self, part_present: bool, cycle_start: bool, operator_reset: bool):
        """The production line's wired inputs (SimulatedLine); unmapped ones are skipped."""
        with self.lock:
            for name, value in (
                ("part_present", part_present),
                ("cycle_start", cycle_start),
                ("operator_reset", operator_reset),
            ):
                if self.map.feedback(name) is not None:
                    self.program.set_input(name, bool(value))

    def line_report(self) -> tuple[bool, int]:
        """(cycle_done, result_code) as the stack last wrote them (SimulatedLine)."""
        with self.lock:
            p = self.program
            return bool(p.command("cycle_done", False)), int(p.command("result_code", 0) or 0)

    def status(self) -> dict:
        """The PLC's state for the virtual cell's ``status`` reply."""
        with self.lock:
            p = self.program
            return {
                "plc": {
                    "ready": p.ready,
                    "valve_flowing": p.paint_flowing,
                    "estop_pressed": p.estop_pressed,
                    "door_closed": p.door_closed,
                    "pressure_bar": p.pressure_bar,
                    "fault_code": p.fault_code,
                    "watchdog_trips_s": list(p.watchdog_trips),
                    "program_active": p.in_program if self.map.command("program_active") else None,
                    "requests": self.requests,
                    "killed": self.killed,
                }
            }

    def simulated_open(self, t: float | None = None) -> bool:
        """Whether paint really flows (:class:`stack.hal.protocols.SimulatedValveState`), at
        PLC time ``t`` if given: a simulated arm asks at the end of its step."""
        with self.lock:
            p = self.program
            if t is not None:
                p.note_valve(max(float(t), p.t))
            return p.paint_flowing

    def report(self) -> dict:
        """What the PLC did: watchdog trips, program starts / ends, faults staged, flow
        events, its state now."""
        with self.lock:
            p = self.program
            return {
                "endpoint": {
                    "host": self.listen[0],
                    "port": self.address[1] if self.address else None,
                    "device_id": self.device_id,
                },  # fmt: skip
                "clock": self.clock,
                "watchdog_s": self.watchdog_s,
                "requests": self.requests,
                "refused_requests": self.refused,
                "watchdog_trips_s": list(p.watchdog_trips),
                "program_starts_s": list(p.program_starts),
                "program_ends_s": list(p.program_ends),
                "faults_staged": [{"t": t, "kind": k} for t, k in self.fired],
                "paint_flow_events": [{"t": t, "flowing": f} for t, f in p.valve_events],
                "valve_delays_s": {"open": p.valve.open_delay_s, "close": p.valve.close_delay_s},
                "fault_code": p.fault_code,
                "fault": FAULT_CODES.get(p.fault_code, "unknown"),
                "plc_ready": p.ready,
                "program_active": p.in_program if self.map.command("program_active") else None,
                "paint_flowing": p.paint_flowing,
                "atomising_air": p.atomising_air,
                "fan_air": p.fan_air,
            }

    # ------------------------------------------------------------------ datastore
    def device_ids(self) -> list[int]:
        return [self.device_id]

    async def async_getValues(self, device_id, func_code, address, count=1):  # noqa: N802
        return await self._request(device_id, func_code, address, count, None)

    async def async_setValues(self, device_id, func_code, address, values):  # noqa: N802
        r = await self._request(device_id, func_code, address, len(values), list(values))
        return r if isinstance(r, ExcCodes) else None

    async def _request(self, device_id, fc, address, count, values):
        """One request as it came over the wire (pymodbus' server calls this)."""
        self.requests += 1
        if device_id != self.device_id:
            return ExcCodes.GATEWAY_NO_RESPONSE
        table = TABLE_OF_FUNCTION.get(fc)
        if table is None:
            return ExcCodes.ILLEGAL_FUNCTION
        if FaultKind.PLC_NO_ANSWER in self._link_faults:
            if self._hang is None:
                self._hang = asyncio.Event()
            await self._hang.wait()
        slow = self._link_faults.get(FaultKind.PLC_SLOW_ANSWERS)
        if slow is not None:
            await asyncio.sleep(slow.delay_s)
        exc = self._link_faults.get(FaultKind.PLC_EXCEPTION)
        if exc is not None and exc.table == table and address <= exc.address < address + count:
            return ExcCodes(exc.code)
        with self.lock:
            t = self.now()
            span = range(address, address + count)
            touched = [self.map.at(table, a) for a in span]
            if any(s is None for s in touched) or (
                values is not None
                and any(
                    s.direction != "commands"
                    or s.addresses[0] not in span
                    or s.addresses[-1] not in span
                    for s in touched
                )  # fmt: skip
            ):
                self.refused += 1
                if values is not None:
                    self._record(t, table, address, None, values, refused=True)
                return ExcCodes.ILLEGAL_ADDRESS
            image = self.program.image[table]
            if values is not None:
                for i, v in enumerate(values):
                    image[address + i] = bool(v) if table in BIT_TABLES else int(v) & 0xFFFF
                for s in dict.fromkeys(touched):
                    self._record(t, table, s.address, s, None)
            self._scan(t)
            return [image[a] for a in span]

    def _record(self, t, table, address, s, raw, refused=False) -> None:
        if refused:
            self._received.append({"t": t, "table": table, "address": address, "raw": list(raw),
                                   "refused": True})  # fmt: skip
            return
        value = self.program.get(s)
        last = self._received[-1] if self._received else None
        if s.name == "heartbeat" and last is not None and last.get("signal") == "heartbeat":
            last.update(until_s=t, writes=last["writes"] + 1, value=value)
            return
        entry = {"t": t, "signal": s.name, "value": value, "table": table, "address": s.address}
        if s.name == "heartbeat":
            entry.update(until_s=t, writes=1)
        self._received.append(entry)

    # ------------------------------------------------------------------ link faults
    def _call(self, fn) -> None:
        if self._loop is not None and self._loop.is_running():
            self._loop.call_soon_threadsafe(fn)

    def _new_hang(self) -> None:
        self._hang = asyncio.Event()

    def _release_hang(self) -> None:
        if self._hang is not None:
            self._hang.set()
        self._hang = None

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

    # ------------------------------------------------------------------ server
    def start(self, timeout_s: float = 5.0) -> dict:
        """Listen; the endpoint ``{"host", "port", "device_id"}`` once it does."""
        if self._thread is None:
            started, errors = threading.Event(), []
            self._thread = threading.Thread(
                target=self._serve, args=(started, errors), name="simulated-plc", daemon=True
            )
            self._thread.start()
            if not started.wait(timeout_s) or errors:
                self.close()
                why = errors[0] if errors else "timed out"
                raise RuntimeError(f"simulated PLC did not start on {self.listen}: {why}")
        return {
            "modbus": {
                "host": self.address[0],
                "port": self.address[1],
                "device_id": self.device_id,
            },
            "plc_watchdog_s": self.watchdog_s,
        }

    def _serve(self, started: threading.Event, errors: list) -> None:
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

    async def _main(self, started: threading.Event, errors: list) -> None:
        self._stop = asyncio.Event()
        # pymodbus wants a device to build its server; this object then is the datastore
        placeholder = SimDevice(self.device_id, simdata=[SimData(0, datatype=DataType.REGISTERS)])
        try:
            if self.tls is not None:
                ctx = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
                ctx.load_cert_chain(*self.tls)
                server = ModbusTlsServer(placeholder, address=self.listen, sslctx=ctx)
            else:
                server = ModbusTcpServer(placeholder, address=self.listen)
            server.context = self
            self._server = server
            await server.serve_forever(background=True)
            self.address = tuple(server.transport.sockets[0].getsockname()[:2])
        except Exception as exc:
            errors.append(exc)
            started.set()
            return
        self._t0 = time.monotonic()
        started.set()
        try:
            while not self._stop.is_set():
                # lock-step: scans come with the steps and the requests
                free = self.clock == "host" or self._free_since is not None
                if free:
                    with self.lock:
                        self._scan(self.now())
                await asyncio.sleep(self.scan_period_s if free else 0.01)
        finally:
            with contextlib.suppress(Exception):
                self._release_hang()
                await server.shutdown()

    def close(self) -> None:
        """Stop serving and join the server thread (idempotent)."""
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

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _loopback(host: str) -> bool:
    """127.0.0.0/8, ::1 or localhost: nothing served leaves the machine."""
    return host in ("localhost", "::1") or host.startswith("127.")
