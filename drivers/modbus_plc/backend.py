"""``modbus-plc``: the spray valve, paint supply and cell I/O on a PLC over Modbus.

Provides the HAL's valve and cell I/O (``provides = {"valve", "io"}``); the arm comes from
another driver (e.g. ``drake-sim``). Reads and writes inside the control loop never wait on
the network: they touch the I/O worker's latest :class:`~.worker.Snapshot` and its commands.
The driver talks to a PLC by address and port only; a simulated PLC (``drivers.sim_plc``) is
reached the same way and cannot be told apart.

Lifecycle (docs/plc.md):

* ``configure``: connect (with backoff, each try reported), read every mapped address once
  (an exception answer names the address and the code's meaning), measure the request round
  trip, start the I/O worker (in real time a process of its own), whose heartbeat keeps the
  PLC ready;
* ``activate`` (the program starts): ``program_active`` where mapped (the PLC's watchdog is
  armed by it), atomising and fan air on, the PLC reports ready;
* ``set_flow`` (before the first open, and when a stroke's planned flow changes): the paint
  flow and air set-points of the plan; the valve does not open at 0 % flow;
* ``deactivate`` (every ending): the valve closed and confirmed, the air off after
  ``post_purge_s``, then ``program_active`` cleared (the program ended: the heartbeat may
  stop); ``close`` stops the heartbeat.

A lost link is a fault: no request is sent after it during the run (the PLC watchdog closes
the valve, the fault text and the log say so); ``reset`` reconnects with backoff.

Pacing: in a real-time run the worker runs free at the control period on the host clock. In a
lock-step run (only against a simulated PLC on the simulated clock) ``cycle`` completes one
exchange per control period, so the PLC sees every command at the simulated time it was
sent; a real PLC is refused in lock-step (its valve runs on wall-clock time).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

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
from .process_worker import ProcessWorker
from .regmap import RegisterMap, default_map
from .worker import IoWorker

log = logging.getLogger(__name__)

#: fault_code values of the PLC contract (docs/plc.md)
FAULT_CODES = {0: "no fault", 1: "heartbeat watchdog tripped", 2: "valve position disagrees"}

#: the cell file keys this driver once had, and where they went
_MOVED = {
    "simulate": "the simulated PLC is a device of its own: name it in the cell's simulated: "
    "section (simulated: {valve: {}}), docs/plc.md",
    "plc": "the simulated PLC's settings go in simulated.valve (docs/plc.md)",
    "atomising_air_setpoint": "air set-points come from the plan: gun.atomising_air in "
    "robot.yaml (docs/plc.md)",
    "fan_air_setpoint": "air set-points come from the plan: gun.fan_air in robot.yaml",
}


def watchdog_time_s(control_period_s: float, configured: float | None = None) -> float:
    """The PLC's heartbeat watchdog: as configured, else 3 control periods and >= 20 ms."""
    return configured if configured is not None else max(3 * control_period_s, 0.020)


class ModbusPlcOptions(LinkOptions):
    """``hardware.valve`` / ``hardware.io`` options of the ``modbus-plc`` driver."""

    register_map: RegisterMap = Field(default_factory=default_map)
    # a snapshot older than this is a fault ("no answer from PLC for 40 ms")
    max_snapshot_age_s: float = Field(0.04, gt=0, le=5)
    # lock-step only: host time one exchange may take before it is a fault; None = until it
    # completes or a request times out (host stalls on a shared machine are no PLC fault)
    lockstep_deadline_s: float | None = Field(None, gt=0, le=60)
    # the PLC program's heartbeat watchdog as it is programmed (None: 3 control periods, at
    # least 20 ms): what the fault texts and the end-of-program note say
    watchdog_s: float | None = Field(None, ge=0.005, le=10)
    paint_pressure_min: float = Field(1.0, ge=0)  # in the map's paint_pressure unit
    # planned valve events are sent this much early: "measured" = the configure round-trip
    # p50 (rounded to whole control periods by the executor), a number, or 0 to send on time
    valve_lead_s: float | Literal["measured"] = "measured"
    round_trip_samples: int = Field(300, ge=10, le=100_000)
    round_trip_warn_fraction: float = Field(0.1, gt=0, le=1)
    # the end of a program: air stays on this long after the valve closed (the gun purges)
    post_purge_s: float = Field(0.5, ge=0, le=30)
    # real time: the I/O worker in a process of its own (no GIL shared with the control loop)
    # or a thread of the stack's process; lock-step always uses the thread
    io_worker: Literal["process", "thread"] = "process"
    # activate / deactivate: how long the PLC may take to report ready, to take a command
    ready_timeout_s: float = Field(2.0, gt=0, le=60)

    @model_validator(mode="before")
    @classmethod
    def _moved_keys(cls, data: Any) -> Any:
        if isinstance(data, dict):
            for key, where in _MOVED.items():
                if key in data:
                    raise ValueError(f"{key}: no longer an option of modbus-plc; {where}")
        return data

    @model_validator(mode="after")
    def _check_lead(self) -> ModbusPlcOptions:
        if isinstance(self.valve_lead_s, float) and not 0 <= self.valve_lead_s <= 1:
            raise ValueError("valve_lead_s: must be 'measured' or between 0 and 1 s")
        return self


def missing_line_signals(register_map: RegisterMap) -> list[str]:
    """The production-line handshake entries (``deploy serve``, docs/deploy.md) the map
    lacks, as ``commands.x`` / ``feedback.y``: optional in the PLC contract, required only
    when the line starts the cell's programs."""
    cmd, fb = register_map.commands, register_map.feedback
    return [f"feedback.{n}" for n in ("part_present", "cycle_start", "operator_reset")
            if getattr(fb, n) is None] + [f"commands.{n}" for n in ("cycle_done", "result_code")
                                          if getattr(cmd, n) is None]  # fmt: skip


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
class _Program:
    """What the driver commanded in this program, for run.json: times on the driver's clock
    from activation (s)."""

    t0: float = 0.0
    setpoints: list[dict] = field(default_factory=list)  # every set_flow: time and values
    events: list[dict] = field(default_factory=list)  # air on / off, program start / end
    notes: list[str] = field(default_factory=list)
    valve_opened: bool = False
    running: bool = False  # activated, its end not yet sent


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
        return ValveState(
            commanded_open=bool(w.acked_value("valve_open", False)),
            open=bool(snap.values.get("valve_open", False)),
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
                f"commanded: {be.fail_safe()}"
            )
        if open_ and "flow_setpoint" in w.desired and not w.desired["flow_setpoint"]:
            return Result.fail(
                "modbus-plc valve: not opened at a paint flow set-point of 0 %: the program "
                "carries no paint set-points (declare gun.flow_fraction or flow_ml_min in "
                "robot.yaml and re-plan)"
            )
        w.set_command("valve_open", open_)
        if open_:
            be.program.valve_opened = True
        return OK

    def set_flow(
        self,
        flow: float | None = None,
        atomising_air: float | None = None,
        fan_air: float | None = None,
    ) -> Result:
        """Set-points as fractions of full scale; a set-point the map has no entry for is
        left out (the PLC has no regulator for it) and said so once in run.json."""
        be = self._be
        w = be.worker
        if w is None:
            return Result.fail("modbus-plc valve: not configured")
        given = {
            "flow_setpoint": flow,
            "atomising_air_setpoint": atomising_air,
            "fan_air_setpoint": fan_air,
        }
        for name, value in given.items():
            if value is not None and not (math.isfinite(value) and 0.0 <= value <= 1.0):
                return Result.fail(f"modbus-plc valve: {name} {value} outside [0, 1]")
        row: dict = {"t_s": round(be.now() - be.program.t0, 6)}
        for name, value in given.items():
            if value is None:
                continue
            if name not in w.desired:
                note = f"the register map has no {name}: {value:g} not sent"
                if note not in be.program.notes:
                    be.program.notes.append(note)
                continue
            w.set_command(name, float(value))
            row[name] = float(value)
        be.program.setpoints.append(row)
        return OK

    @property
    def command_lead_s(self) -> float:
        """How much earlier than planned a valve event should be written to reach the valve
        on time (``valve_lead_s``: the measured round-trip p50, or as configured)."""
        return self._be.valve_lead

    def fail_safe(self) -> str:
        """What closes the valve when the stack cannot (stack.hal.protocols.ValveFailSafe)."""
        return self._be.fail_safe()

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
            fault = f"PLC not ready (fault code {code}: {FAULT_CODES.get(code, 'unknown')})"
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
        log_dir: Path | None = None,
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
        self.link: Link | None = None
        self.worker: IoWorker | ProcessWorker | None = None
        self.configure_round_trip_s: list[float] = []
        self.valve_lead: float = 0.0
        self.warnings: list[str] = []
        self.program = _Program()
        self.end_of_program: list[dict] = []
        self._plc_time = 0.0
        self._cell = None
        self._log_dir = log_dir
        self._log_handler: logging.Handler | None = None
        self.stall: str | None = None  # lock-step: an exchange that missed its deadline

    @classmethod
    def create(cls, options: ModbusPlcOptions, context) -> ModbusPlcBackend:
        """Not configured yet. A real PLC needs a real-time run (its valve runs on the wall
        clock); a simulated one hosted on the simulated clock may run in lock-step."""
        simulated_time = bool(getattr(context, "simulated_time", False))
        simulated_roles = set(getattr(context, "simulated_roles", ()) or ())
        if simulated_time and not simulated_roles & {"valve", "io"}:
            raise ConfigError(
                "modbus-plc: a real PLC runs on wall-clock time; run in real time "
                "(--realtime) or simulate the PLC (simulated: {valve: {}})"
            )
        gun = getattr(getattr(context, "robot", None), "gun", None)
        return cls(
            options,
            context.control_period_s,
            stepped=simulated_time,
            gun_open_delay_s=getattr(gun, "valve_open_delay_s", 0.06),
            gun_close_delay_s=getattr(gun, "valve_close_delay_s", 0.04),
            cell_id=getattr(context, "cell_id", None),
            log_dir=getattr(context, "log_dir", None),
        )

    # ------------------------------------------------------------------ snapshot
    def now(self) -> float:
        """The snapshot clock: simulated time when stepped, host monotonic otherwise."""
        return self._plc_time if self.stepped else time.perf_counter()

    def snapshot_and_age(self):
        snap = self.worker.snapshot
        return snap, max(self.now() - snap.stamp, 0.0)

    def fail_safe(self) -> str:
        wd, close = self.watchdog_s * 1e3, self.gun_delays_s[1] * 1e3
        return (
            f"the PLC heartbeat watchdog closes it within {wd + close:.0f} ms of the last "
            f"heartbeat ({wd:.0f} ms watchdog + {close:.0f} ms valve closing delay)"
        )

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
        if self._log_handler is None:
            self._log_handler = _library_log_to(self._log_dir)
        link_opt = LinkOptions(**o.model_dump(include=set(LinkOptions.model_fields)))
        worker = None
        if not self.stepped and o.io_worker == "process":
            worker = ProcessWorker(link_opt, o.register_map, self.period_s, self.watchdog_s)
            worker.spawn()  # imports while the round trip is measured
        self.link = Link(link_opt, o.register_map)
        try:
            self.link.connect_with_backoff(report=self._warn)
            self._read_all()
            self._measure_round_trip()
        except (LinkLost, PlcException) as exc:
            self.link.close()
            if worker is not None:
                worker.stop()
            return Result.fail(f"modbus-plc: {exc}")
        try:
            self._start_worker(worker)
        except LinkLost as exc:
            return Result.fail(f"modbus-plc: {exc}")
        return None

    def _warn(self, text: str) -> None:
        log.info(text)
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

    def _start_worker(self, worker: ProcessWorker | None) -> None:
        if worker is not None:  # its own connection: ours is not needed any more
            self.link.close()
            worker.start()
            self.worker = worker
            return
        w = IoWorker(self.link, self.options.register_map, self.period_s, self.stepped,
                     self.watchdog_s)  # fmt: skip
        w.exchange(self.now())  # a first snapshot before anyone reads
        self.worker = w
        w.start()

    def _activate_device(self) -> Result | None:
        """The program starts: ``program_active`` (the PLC's watchdog is armed by it), the
        air on; the PLC reports ready and took both."""
        w = self.worker
        self.program = _Program(t0=self.now(), running=True)
        self.end_of_program = []
        names = [n for n in ("program_active", "atomising_air_on", "fan_air_on") if n in w.desired]
        for name in names:
            w.set_command(name, True)
        if "program_active" not in w.desired:
            self.program.notes.append(
                "the register map has no program_active: the PLC cannot be told when the "
                f"program ends, so its heartbeat watchdog trips {self.watchdog_s * 1e3:.0f} ms "
                "after the driver closes (fault code 1 until the next heartbeat): expected"
            )
        ok = self._exchange_until(
            lambda: (
                all(w.acked_value(n) is True for n in names)
                and bool(w.snapshot.values.get("plc_ready", False))
            ),
            self.options.ready_timeout_s,
        )
        self._event("program start" if "program_active" in names else "air on", ok)
        if not ok:
            return Result.fail(
                f"modbus-plc: the PLC did not take the program start / report ready within "
                f"{self.options.ready_timeout_s:g} s"
            )
        return None

    def _deactivate_device(self) -> Result | None:
        return self._end_program()

    def _end_program(self) -> Result | None:
        """The end of a program, whatever ended it: the valve closed and confirmed, the air
        off after the post-purge, then ``program_active`` cleared."""
        w = self.worker
        if w is None or not self.program.running:
            return None
        self.program.running = False
        if w.lost is not None:
            self._step("end of program", False, f"link lost: {self.fail_safe()}")
            return Result.fail(f"modbus-plc: link to the PLC lost; {self.fail_safe()}")
        problems = []
        w.set_command("valve_open", False)
        closing = self.gun_delays_s[1] + 0.2 + self.options.max_snapshot_age_s
        closed = self._exchange_until(
            lambda: (
                w.acked_value("valve_open") is False
                and not w.snapshot.values.get("valve_open", True)
            ),
            closing,
        )
        if closed:
            self._step("valve closed", True, "confirmed by the PLC's valve feedback")
        else:  # the heartbeat stops now and the program is left running: the watchdog trips
            w.hold_heartbeat_now()
            self._step("valve closed", False, f"close sent, not confirmed; {self.fail_safe()}")
            problems.append(f"valve close sent, not confirmed; {self.fail_safe()}")
        if self.program.valve_opened and closed and self.options.post_purge_s > 0:
            self._exchange_until(lambda: False, self.options.post_purge_s)
            self._step("post-purge", True, f"air on {self.options.post_purge_s:g} s after")
        air = [n for n in ("atomising_air_on", "fan_air_on") if n in w.desired]
        air += [n for n, on in (("atomising_air_setpoint", "atomising_air_on"),
                                ("fan_air_setpoint", "fan_air_on"))
                if n in w.desired and on not in w.desired]  # fmt: skip
        for name in air:
            w.set_command(name, False if name.endswith("_on") else 0.0)
        if air:
            ok = self._exchange_until(
                lambda: all(not w.acked_value(n, True) for n in air), self.options.ready_timeout_s
            )
            self._step("air off", ok, ", ".join(air))
            if not ok:
                problems.append("air off not confirmed")
        if not closed:
            self._step("program ended", False, "not sent: the PLC watchdog ends it (fault 1)")
        elif "program_active" in w.desired:
            w.set_command("program_active", False)
            ok = self._exchange_until(
                lambda: w.acked_value("program_active") is False, self.options.ready_timeout_s
            )
            self._step("program ended", ok, "program_active cleared: the heartbeat may stop")
            if not ok:
                problems.append("the PLC did not take the end of the program")
        else:
            self._step("program ended", True, self.program.notes[0] if self.program.notes else "")
        return Result.fail("modbus-plc: " + "; ".join(problems)) if problems else None

    def _exchange_until(self, done, timeout_s: float) -> bool:
        """Wait (host time) until ``done()``; in lock-step, run the exchanges meanwhile (the
        simulated PLC runs on the wall clock outside the loop)."""
        deadline = time.perf_counter() + timeout_s
        w = self.worker
        while True:
            if self.stepped and w.running:
                w.step(self.now(), self.options.timeout_s * 4 + 1.0)
            if done():
                return True
            if time.perf_counter() >= deadline or w.lost is not None:
                return bool(done())
            time.sleep(min(self.period_s, 0.01))

    def _step(self, step: str, ok: bool, detail: str = "") -> None:
        self.end_of_program.append(
            {
                "step": step,
                "ok": bool(ok),
                "t_s": round(self.now() - self.program.t0, 6),
                "detail": detail,
            }  # fmt: skip
        )
        (log.info if ok else log.warning)("modbus-plc: end of program: %s %s", step, detail)

    def _event(self, what: str, ok: bool) -> None:
        self.program.events.append(
            {"event": what, "ok": bool(ok), "t_s": round(self.now() - self.program.t0, 6)}
        )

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
        o = self.options
        worker = None
        if not self.stepped and o.io_worker == "process":
            link_opt = LinkOptions(**o.model_dump(include=set(LinkOptions.model_fields)))
            worker = ProcessWorker(link_opt, o.register_map, self.period_s, self.watchdog_s)
            worker.spawn()
        try:
            self.link.connect_with_backoff(report=self._warn)
            self._read_all()
            self._start_worker(worker)
        except (LinkLost, PlcException) as exc:
            if worker is not None:
                worker.stop()
            return Result.fail(f"modbus-plc: {exc}")
        return None

    def _close_device(self) -> None:
        w = self.worker
        if self.program.running and w is not None and w.lost is None:
            self._end_program()  # a cell closed without deactivate (a fault) ends it too
        self._stop_worker()
        if self._log_handler is not None:
            _release_library_log(self._log_handler)
            self._log_handler = None

    # ------------------------------------------------------------------ cycle
    def bind(self, cell) -> None:
        self._cell = cell

    def cycle(self, t: float, period: float) -> Result:
        if not self.stepped or self.worker is None:
            return OK
        sim_t = getattr(self._cell, "simulated_time_s", None) if self._cell else None
        self._plc_time = float(sim_t) if sim_t is not None else t + period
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
        """Modbus figures for run.json: round trips, worker rate, valve-command latency, what
        was commanded (set-points, air, program start and end), and the valve stroke by
        stroke with the delays the link measured."""
        w = self.worker
        out: dict = {
            "endpoint": self.link.opt.endpoint() if self.link else None,
            "pacing": "lock-step (simulated clock)" if self.stepped else "free (host clock)",
            "io_worker": "thread" if self.stepped else self.options.io_worker,
            "round_trip_ms_configure": _stats_ms(self.configure_round_trip_s),
            "valve_lead_s": self.valve_lead,
            "watchdog_s": self.watchdog_s,
            "warnings": list(self.warnings),
            "commanded": {
                "setpoints": list(self.program.setpoints),
                "events": list(self.program.events),
                "end_of_program": list(self.end_of_program),
                "notes": list(self.program.notes),
            },
        }
        stats = None
        if w is not None:
            stats = w.refresh_stats() if isinstance(w, ProcessWorker) else w.stats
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
        out.update(self._valve_figures(stats.valve_trace if stats is not None else []))
        return out

    def _valve_figures(self, trace: list[tuple[float, str, bool]]) -> dict:
        """Stroke by stroke from what the link saw: when the PLC took each open / close and
        when its valve feedback followed, i.e. the valve's own delays as measured here,
        against the delays robot.yaml declares (which the plan was made for): a positive
        difference is paint that started / stopped that much later than planned."""
        opening, closing = self.gun_delays_s
        rows: list[dict] = []
        for t, kind, is_open in trace:
            r = rows[-1] if rows else None
            if kind == "command" and is_open:
                rows.append({"command_open": t})
            elif r is None:
                continue
            elif kind == "command":
                r.setdefault("command_close", t)
            elif is_open and "command_close" not in r:
                r.setdefault("feedback_open", t)
            elif not is_open and "command_close" in r and "feedback_open" in r:
                r.setdefault("feedback_closed", t)
        rows = [r for r in rows if "command_close" in r]
        strokes, measured = [], {"open": [], "close": []}
        for i, r in enumerate(rows):
            row = {"stroke": i, "commanded_s": r["command_close"] - r["command_open"]}
            if "feedback_closed" in r:
                d_open = r["feedback_open"] - r["command_open"]
                d_close = r["feedback_closed"] - r["command_close"]
                measured["open"].append(d_open)
                measured["close"].append(d_close)
                row.update(
                    reported_open_s=r["feedback_closed"] - r["feedback_open"],
                    open_delay_ms=d_open * 1e3,
                    close_delay_ms=d_close * 1e3,
                    paint_start_late_ms=(d_open - opening) * 1e3,
                    paint_stop_late_ms=(d_close - closing) * 1e3,
                )
            strokes.append(row)
        return {
            "valve_delays_ms": {
                "declared": {"open": opening * 1e3, "close": closing * 1e3},
                "measured_open": _stats_ms(measured["open"]),
                "measured_close": _stats_ms(measured["close"]),
                "resolution_ms": self.period_s * 1e3,
            },
            "valve_per_stroke": strokes,
        }


# ---------------------------------------------------------------------- pymodbus' own log
_LIBRARY_LOGGERS = ("pymodbus",)


def _library_log_to(log_dir: Path | None) -> logging.Handler | None:
    """pymodbus' own log lines (a refused connect, a timeout) go to ``modbus.log`` in the
    run's folder, not the terminal: the driver's fault text says the same in one line."""
    if log_dir is None:
        handler: logging.Handler = logging.NullHandler()
    else:
        Path(log_dir).mkdir(parents=True, exist_ok=True)
        handler = logging.FileHandler(Path(log_dir) / "modbus.log", encoding="utf-8")
        handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(levelname)s %(message)s"))
    for name in _LIBRARY_LOGGERS:
        logger = logging.getLogger(name)
        logger.addHandler(handler)
        logger.propagate = False
    return handler


def _release_library_log(handler: logging.Handler) -> None:
    for name in _LIBRARY_LOGGERS:
        logger = logging.getLogger(name)
        logger.removeHandler(handler)
        if not logger.handlers:
            logger.propagate = True
    handler.close()
