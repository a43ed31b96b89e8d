"""``modbus-plc``: the spray valve, paint supply and cell I/O on a PLC over Modbus.

Provides the HAL's valve and cell I/O (``provides = {"valve", "io"}``); the arm comes from
another driver (e.g. ``drake-sim``). Reads and writes inside the control loop never wait on
the network: they touch the I/O worker's latest :class:`~.worker.Snapshot` and its command
dict. With ``simulate: true`` the backend starts :class:`~.plc_sim.SimulatedPlc` in-process
(same register map) and connects to it over TCP on loopback.

Lifecycle: ``configure`` connects (with backoff, each try reported), reads every mapped
address once (an exception answer names the address and the code's meaning), measures the
request round trip (p50 / p99 over ``round_trip_samples`` requests, warns when it is a large
share of the valve's delays) and starts the worker, whose heartbeat keeps the PLC ready.
A lost link is a fault: no request is sent after it during the run (the PLC watchdog closes
the valve, the fault text and the log say so); ``reset`` reconnects with backoff.

Pacing: in a real-time run the worker runs free at the control period on the host clock. In a
lock-step simulated run (only with ``simulate: true``) the simulated PLC runs on the
simulated clock and ``cycle`` completes one exchange per control period, so the PLC sees
every command at the simulated time it was sent; a real PLC is refused in lock-step (its
valve runs on wall-clock time).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from stack.errors import ConfigError
from stack.hal.checks import CheckContext, CheckItem
from stack.hal.interfaces import (
    OK,
    Backend,
    CellInputs,
    CellIOInterface,
    Lifecycle,
    Result,
    ValveInterface,
    ValveState,
)
from stack.hal.protocols import LineInputs

from . import commissioning
from .link import Link, LinkLost, LinkOptions, PlcException
from .plc_sim import FAULT_CODES, PlcSimOptions, SimulatedPlc, watchdog_time_s
from .regmap import RegisterMap, default_map
from .worker import IoWorker

log = logging.getLogger(__name__)


class ModbusPlcOptions(LinkOptions):
    """``hardware.valve`` / ``hardware.io`` options of the ``modbus-plc`` driver."""

    register_map: RegisterMap = Field(default_factory=default_map)
    # a snapshot older than this is a fault ("no answer from PLC for 40 ms")
    max_snapshot_age_s: float = Field(0.04, gt=0, le=5)
    # lock-step only: host time one exchange may take before it is a fault; None = until it
    # completes or a request times out (host stalls on a shared machine are no PLC fault)
    lockstep_deadline_s: float | None = Field(None, gt=0, le=60)
    # the PLC program's heartbeat watchdog (None: 3 control periods, at least 20 ms); the
    # simulated PLC runs it, for a real PLC it is what its program is declared to do
    watchdog_s: float | None = Field(None, ge=0.005, le=10)
    paint_pressure_min: float = Field(1.0, ge=0)  # in the map's paint_pressure unit
    # planned valve events are sent this much early: "measured" = the configure round-trip
    # p50 (rounded to whole control periods by the executor), a number, or 0 to send on time
    valve_lead_s: float | Literal["measured"] = "measured"
    round_trip_samples: int = Field(300, ge=10, le=100_000)
    round_trip_warn_fraction: float = Field(0.1, gt=0, le=1)
    atomising_air_setpoint: float | None = Field(None, ge=0, le=1)
    fan_air_setpoint: float | None = Field(None, ge=0, le=1)
    simulate: bool = False  # start the simulated PLC in-process and connect to it
    plc: PlcSimOptions = PlcSimOptions()

    @model_validator(mode="after")
    def _check_sim(self) -> ModbusPlcOptions:
        if self.simulate and self.transport == "rtu":
            raise ValueError("simulate: the simulated PLC serves TCP (or TLS), not RTU")
        if self.plc.watchdog_s is not None:
            raise ValueError("plc.watchdog_s: set watchdog_s of the driver (the PLC runs it)")
        if isinstance(self.valve_lead_s, float) and not 0 <= self.valve_lead_s <= 1:
            raise ValueError("valve_lead_s: must be 'measured' or between 0 and 1 s")
        return self


def _stats_ms(samples) -> dict:
    a = np.asarray(samples, float)
    if not len(a):
        return {"n": 0}
    return {
        "n": int(len(a)),
        "p50": float(np.percentile(a, 50) * 1e3),
        "p99": float(np.percentile(a, 99) * 1e3),
        "max": float(a.max() * 1e3),
    }


@dataclass
class _ValveLog:
    """Valve transitions for the per-stroke report: (time, open) in each time base."""

    commanded: list[tuple[float, bool]] = field(default_factory=list)  # write(t): executor t
    reported: list[tuple[float, bool]] = field(default_factory=list)  # read(t) feedback


class ModbusValve(ValveInterface):
    def __init__(self, backend: ModbusPlcBackend):
        super().__init__()
        self._be = backend

    def read(self, t: float | None = None, period: float | None = None) -> ValveState:
        be = self._be
        w = be.worker
        if w is None:
            return ValveState(False, False, fault="modbus-plc: not configured")
        snap, age = be.snapshot_and_age()
        is_open = bool(snap.values.get("valve_open", False))
        log_ = be.valve_log.reported
        if t is not None and (not log_ or log_[-1][1] != is_open):
            log_.append((t, is_open))
        return ValveState(
            commanded_open=bool(w.acked.get("valve_open", False)),
            open=is_open,
            flow_setpoint=w.desired.get("flow_setpoint"),
            atomising_air_setpoint=w.desired.get("atomising_air_setpoint"),
            fault=be.link_fault(age),
            age_s=age,
        )

    def write(self, t: float, period: float, open_: bool) -> Result:
        be = self._be
        w = be.worker
        if w is None:
            return Result.fail("modbus-plc valve: not configured")
        open_ = bool(open_)
        if open_ and self.state is not Lifecycle.ACTIVE:
            return Result.fail(f"modbus-plc valve: cannot open while {self.state}")
        if w.lost is not None:
            w.set_command("valve_open", False)
            return Result.fail(
                f"modbus-plc valve: link to the PLC lost ({w.lost}); the valve cannot be "
                f"commanded: the PLC heartbeat watchdog closes the valve after "
                f"{be.watchdog_s * 1e3:.0f} ms"
            )
        cmd = be.valve_log.commanded
        if not cmd or cmd[-1][1] != open_:
            cmd.append((t, open_))
        w.set_command("valve_open", open_)
        return OK

    def set_flow(self, flow: float | None = None, atomising_air: float | None = None) -> Result:
        w = self._be.worker
        if w is None:
            return Result.fail("modbus-plc valve: not configured")
        for name, value in (("flow_setpoint", flow), ("atomising_air_setpoint", atomising_air)):
            if value is None:
                continue
            if not (math.isfinite(value) and 0.0 <= value <= 1.0):
                return Result.fail(f"modbus-plc valve: {name} {value} outside [0, 1]")
            if name not in w.desired:
                return Result.fail(f"modbus-plc valve: the register map has no {name}")
            w.set_command(name, float(value))
        return OK

    @property
    def command_lead_s(self) -> float:
        """How much earlier than planned a valve event should be written to reach the valve
        on time (``valve_lead_s``: the measured round-trip p50, or as configured)."""
        return self._be.valve_lead

    def simulated_open(self, t: float | None = None) -> bool | None:
        """Simulation only: whether paint really flows at the simulated PLC, for a simulated
        arm that lays film (at simulated time ``t`` in a lock-step run: the end of its
        step); None with a real PLC."""
        be = self._be
        if be.plc is None:
            return None
        return be.plc.valve_flowing(t if be.stepped else None)

    def _on_error(self, reason: str) -> None:
        w = self._be.worker
        if w is not None:
            w.set_command("valve_open", False)


class ModbusCellIO(CellIOInterface):
    def __init__(self, backend: ModbusPlcBackend):
        super().__init__()
        self._be = backend

    def read(self, t: float | None = None, period: float | None = None) -> CellInputs:
        be = self._be
        if be.worker is None:
            return CellInputs(False, False, False, fault="modbus-plc: not configured")
        snap, age = be.snapshot_and_age()
        v = snap.values
        fault = be.link_fault(age)
        if fault is None and not v.get("plc_ready", False):
            code = int(v.get("fault_code", 0) or 0)
            meaning = FAULT_CODES.get(code, "unknown")
            fault = f"PLC not ready (fault code {code}: {meaning})"
        elif fault is None and v.get("fault_code"):
            code = int(v["fault_code"])
            fault = f"PLC fault code {code} ({FAULT_CODES.get(code, 'unknown')})"
        pressure = v.get("paint_pressure", 0.0)
        return CellInputs(
            estop_pressed=not v.get("estop_chain_closed", False),
            door_closed=bool(v.get("door_closed", False)),
            paint_pressure_ok=pressure >= be.options.paint_pressure_min,
            fault=fault,
            age_s=age,
        )


class ModbusPlcBackend(Backend):
    """Valve and cell I/O on a Modbus PLC (see the module doc and docs/plc.md)."""

    driver_name: ClassVar[str] = "modbus-plc"
    provides: ClassVar[frozenset[str]] = frozenset({"valve", "io"})
    Options: ClassVar[type[ModbusPlcOptions]] = ModbusPlcOptions

    def __init__(
        self,
        options: ModbusPlcOptions,
        control_period_s: float,
        stepped: bool = False,
        gun_open_delay_s: float = 0.06,
        gun_close_delay_s: float = 0.04,
        cell_id: dict | None = None,
    ):
        super().__init__(name="modbus-plc", cell_id=dict(cell_id or {}))
        self.options = options
        self.period_s = float(control_period_s)
        self.stepped = stepped
        self.gun_delays_s = (gun_open_delay_s, gun_close_delay_s)
        self.watchdog_s = watchdog_time_s(self.period_s, options.watchdog_s)
        self.valve = ModbusValve(self)
        self.io = ModbusCellIO(self)
        self.arm = None
        self.plc: SimulatedPlc | None = None
        self.link: Link | None = None
        self.worker: IoWorker | None = None
        self.configure_round_trip_s: list[float] = []
        self.valve_lead: float = 0.0
        self.warnings: list[str] = []
        self.valve_log = _ValveLog()
        self._plc_time = 0.0
        self._cell = None
        self.stall: str | None = None  # lock-step: an exchange that missed its deadline

    @classmethod
    def create(cls, options: ModbusPlcOptions, context) -> ModbusPlcBackend:
        """Not configured yet. A real PLC needs a real-time run (its valve runs on the wall
        clock); the simulated one follows the simulated clock in a lock-step run."""
        simulated_time = bool(getattr(context, "simulated_time", False))
        if simulated_time and not options.simulate:
            raise ConfigError(
                "modbus-plc: a real PLC runs on wall-clock time; run in real time "
                "(--realtime) or set simulate: true"
            )
        gun = getattr(getattr(context, "robot", None), "gun", None)
        return cls(
            options,
            context.control_period_s,
            stepped=simulated_time,
            gun_open_delay_s=getattr(gun, "valve_open_delay_s", 0.06),
            gun_close_delay_s=getattr(gun, "valve_close_delay_s", 0.04),
            cell_id=getattr(context, "cell_id", None),
        )

    # ------------------------------------------------------------------ snapshot
    def now(self) -> float:
        """The snapshot clock: simulated PLC time when stepped, host monotonic otherwise."""
        return self._plc_time if self.stepped else time.perf_counter()

    def snapshot_and_age(self):
        snap = self.worker.snapshot
        return snap, max(self.now() - snap.stamp, 0.0)

    def link_fault(self, age: float) -> str | None:
        w = self.worker
        if w.lost is not None:
            return (
                f"connection to the PLC lost ({w.lost}); the stack cannot command the valve: "
                f"the PLC heartbeat watchdog closes the valve after {self.watchdog_s * 1e3:.0f} ms"
            )
        if w.error is not None:
            return w.error
        if self.stall is not None:
            return f"{self.stall}{self._watchdog_note()}"
        if age > self.options.max_snapshot_age_s:
            return f"no answer from PLC for {age * 1e3:.0f} ms{self._watchdog_note()}"
        return None

    def _watchdog_note(self) -> str:
        return (
            f" (without a heartbeat the PLC heartbeat watchdog closes the valve after "
            f"{self.watchdog_s * 1e3:.0f} ms)"
        )

    # ------------------------------------------------------------------ lifecycle hooks
    def _configure_device(self) -> Result | None:
        o = self.options
        if o.simulate and self.plc is None:
            self.plc = SimulatedPlc(
                o.register_map,
                o.plc.model_copy(update={"watchdog_s": self.watchdog_s}),
                control_period_s=self.period_s,
                device_id=o.device_id,
                gun_open_delay_s=self.gun_delays_s[0],
                gun_close_delay_s=self.gun_delays_s[1],
                clock="external" if self.stepped else "host",
            )
            try:
                host, port = self.plc.start()
            except RuntimeError as exc:
                return Result.fail(f"modbus-plc: {exc}")
            fields = o.model_dump(include=set(LinkOptions.model_fields))
            link_opt = LinkOptions(**{**fields, "host": host, "port": port})
        else:
            link_opt = LinkOptions(**o.model_dump(include=set(LinkOptions.model_fields)))
        self.link = Link(link_opt, o.register_map)
        try:
            self.link.connect_with_backoff(report=self._warn)
            self._read_all()
            self._measure_round_trip()
        except (LinkLost, PlcException) as exc:
            self.link.close()
            return Result.fail(f"modbus-plc: {exc}")
        self._start_worker()
        return None

    def _warn(self, text: str) -> None:
        log.warning(text)
        self.warnings.append(text)

    def _read_all(self) -> None:
        """Every mapped address once (commands read back too)."""
        for name, p in self.options.register_map.points().items():
            try:
                self.link.read_point(name, p)
            except PlcException as exc:
                raise PlcException(f"{name} at {p.where()}: {exc}") from None

    def _measure_round_trip(self) -> None:
        block = self.options.register_map.read_blocks()[0]
        samples = []
        for _ in range(self.options.round_trip_samples):
            t0 = time.perf_counter()
            self.link.read_block(block)
            samples.append(time.perf_counter() - t0)
        self.configure_round_trip_s = samples
        p50, p99 = np.percentile(samples, [50, 99])
        lead = self.options.valve_lead_s
        self.valve_lead = float(p50) if lead == "measured" else float(lead)
        shortest = min(self.gun_delays_s)
        if shortest > 0 and p99 > self.options.round_trip_warn_fraction * shortest:
            self._warn(
                f"modbus-plc: request round trip p99 {p99 * 1e3:.1f} ms is "
                f"{p99 / shortest:.0%} of the valve's {shortest * 1e3:.0f} ms delay: valve "
                "events reach the valve that much late"
            )

    def _start_worker(self) -> None:
        o = self.options
        w = IoWorker(self.link, o.register_map, self.period_s, self.stepped, self.watchdog_s)
        for name, value in (
            ("atomising_air_setpoint", o.atomising_air_setpoint),
            ("fan_air_setpoint", o.fan_air_setpoint),
        ):
            if value is not None and name in w.desired:
                w.desired[name] = value
        w.exchange(self.now())  # a first snapshot before anyone reads
        self.worker = w
        w.start()

    def _activate_device(self) -> Result | None:
        w = self.worker
        for name in ("atomising_air_on", "fan_air_on"):
            if name in w.desired:
                w.set_command(name, True)
        if self.plc is not None:
            self.plc.arm_faults()
        return None

    def _deactivate_device(self) -> Result | None:
        w = self.worker
        if w is not None:
            for name in ("valve_open", "atomising_air_on", "fan_air_on"):
                if name in w.desired:
                    w.set_command(name, False)
        return None

    def _fail_safe(self, reason: str) -> None:
        """Valve closed by command if the link still works (the PLC watchdog otherwise)."""
        self.valve._on_error(reason)

    def _stop_worker(self) -> None:
        if self.worker is not None:
            self.worker.stop()
        if self.link is not None:
            self.link.close()

    def _cleanup_device(self) -> Result | None:
        self._stop_worker()
        self.worker = None
        return None

    def _reset_device(self) -> Result | None:
        """Between runs: reconnect with backoff (each try reported) if the link was lost."""
        w = self.worker
        if w is not None and w.lost is None and w.error is None and self.stall is None:
            return None
        self.stall = None
        self._stop_worker()
        try:
            self.link.connect_with_backoff(report=self._warn)
            self._read_all()
        except (LinkLost, PlcException) as exc:
            return Result.fail(f"modbus-plc: {exc}")
        self._start_worker()
        return None

    def _close_device(self) -> None:
        self._stop_worker()
        if self.plc is not None:
            self.plc.stop()

    # ------------------------------------------------------------------ cycle
    def bind(self, cell) -> None:
        self._cell = cell

    def cycle(self, t: float, period: float) -> Result:
        if not self.stepped or self.worker is None:
            return OK
        sim_t = getattr(self._cell, "simulated_time_s", None) if self._cell else None
        self._plc_time = float(sim_t) if sim_t is not None else t + period
        if self.plc is not None:
            self.plc.advance_to(self._plc_time)
        if self.worker.running:
            # lock-step: the exchange is part of the simulated step (simulated time stands
            # still meanwhile); each request is bounded by timeout_s, so is the wait
            o, w = self.options, self.worker
            budget = o.lockstep_deadline_s
            if budget is None:
                budget = o.timeout_s * (len(w.commands) + len(w.blocks) + 1) + 1.0
            t0 = time.perf_counter()
            if not self.worker.step(self._plc_time, budget) and self.stall is None:
                waited = time.perf_counter() - t0
                self.stall = f"no answer from PLC for {waited * 1e3:.0f} ms"
                log.error("modbus-plc: %s (lock-step exchange missed its deadline)", self.stall)
        return OK

    # ------------------------------------------------------------------ deploy check, serve
    @classmethod
    def transport_checks(cls, options: ModbusPlcOptions, context: CheckContext) -> list[CheckItem]:
        return commissioning.transport_checks(options, context)

    def commissioning_checks(self, context: CheckContext) -> list[CheckItem]:
        return commissioning.checks(self, context)

    def manifest_entries(self) -> dict:
        return commissioning.manifest_entries(self)

    def line_signals_missing(self) -> list[str]:
        return commissioning.line_signals_missing(self.options.register_map)

    def line_inputs(self) -> LineInputs:
        return commissioning.line_inputs(self)

    def line_report(self, cycle_done: bool, result_code: int | None = None) -> None:
        commissioning.line_report(self, cycle_done, result_code)

    # ------------------------------------------------------------------ report
    def run_report(self) -> dict:
        """Modbus figures for run.json: round trips, worker rate, valve-command latency, and
        the valve's open time per stroke against the plan."""
        w = self.worker
        out: dict = {
            "endpoint": self.link.opt.endpoint() if self.link else None,
            "pacing": "lock-step (simulated PLC clock)" if self.stepped else "free (host clock)",
            "simulated_plc": self.plc is not None,
            "round_trip_ms_configure": _stats_ms(self.configure_round_trip_s),
            "valve_lead_s": self.valve_lead,
            "watchdog_s": self.watchdog_s,
            "warnings": list(self.warnings),
        }
        if w is not None:
            stats = w.stats
            end = stats.stopped_at or time.perf_counter()
            wall = end - (stats.started_at or end)
            out.update(
                round_trip_ms_run=_stats_ms(stats.round_trip_s),
                valve_command_latency_ms=_stats_ms(stats.valve_latency_s),
                worker={
                    "exchanges": stats.exchanges,
                    "exchanges_per_s": stats.exchanges / wall if wall > 0 else None,
                    "overruns": stats.overruns,
                },
                link_lost=w.lost,
                plc_error=w.error,
            )
        if self.plc is not None:
            out["plc_watchdog_trips_s"] = self.plc.program.watchdog_trips
        out["valve_per_stroke"] = self._per_stroke()
        return out

    def _per_stroke(self) -> list[dict]:
        """Stroke by stroke: the paint-on time the plan wants (the executor sends the planned
        valve events; paint should flow from open + open delay to close + close delay), the
        time the valve reported open over Modbus and, simulated, the time paint really
        flowed at the PLC; differences in ms."""
        opening, closing = self.gun_delays_s
        sources = {"reported": _intervals(self.valve_log.reported)}
        if self.plc is not None:
            sources["plc_valve"] = _intervals(self.plc.program.valve_events)
        rows = []
        for i, (a, b) in enumerate(_intervals(self.valve_log.commanded)):
            if b is None:
                continue
            want = (b + closing) - (a + opening)
            row = {"stroke": i, "commanded_s": b - a, "planned_paint_s": want}
            for key, iv in sources.items():
                if i < len(iv) and iv[i][1] is not None:
                    got = iv[i][1] - iv[i][0]
                    row[f"{key}_open_s"] = got
                    row[f"{key}_minus_planned_ms"] = (got - want) * 1e3
            rows.append(row)
        return rows


def _intervals(events: list[tuple[float, bool]]) -> list[tuple[float, float | None]]:
    out, start = [], None
    for t, is_open in events:
        if is_open and start is None:
            start = t
        elif not is_open and start is not None:
            out.append((start, t))
            start = None
    if start is not None:
        out.append((start, None))
    return out
