"""A simulated paint-supply PLC: a plugin of its own, written from the contract
(docs/plc.md), that serves its register map over Modbus/TCP on loopback exactly as a real PLC
would. It knows nothing of the stack's driver (``drivers.modbus_plc``): the driver reaches it
like any PLC, by address and port.

* :mod:`.registers` reads the register map (the documented YAML format);
* :mod:`.program` is the PLC program of the contract (valve with its delays, air, flow,
  pressure, heartbeat watchdog, interlocks, the ``program_active`` handshake);
* :mod:`.device` puts it behind a pymodbus server, stages its faults (the shared vocabulary,
  :mod:`stack.hal.faults`) and records every command write it receives.

Registered for the ``modbus-plc`` driver in the ``spraystack.simulated_devices`` entry-point
group (:mod:`stack.hal.simulated`); startable alone::

    python -m drivers.sim_plc --map MAP_OR_CELL.yaml --port 0
"""

from __future__ import annotations

from typing import Any, ClassVar

from pydantic import Field, model_validator

from stack.hal.faults import FaultKind, FaultSpec, check_faults
from stack.options import ConfigPath, Options

from .device import PLC_FAULTS, SimulatedPlc, _loopback
from .program import FAULT_CODES, PlcProgram, contract_watchdog_s
from .registers import MapError, PlcMap, Signal

__all__ = [
    "FAULT_CODES",
    "MapError",
    "PlcMap",
    "PlcProgram",
    "Signal",
    "SimPlcOptions",
    "SimulatedPlc",
    "Simulator",
    "contract_watchdog_s",
]


class SimPlcOptions(Options):
    """The simulated PLC's own settings (``simulated.valve:``): how its program and process
    behave. Seconds, bar, fractions."""

    # the valve the PLC drives; None: the gun's declared delays (robot.yaml)
    valve_open_delay_s: float | None = Field(None, ge=0, le=5)
    valve_close_delay_s: float | None = Field(None, ge=0, le=5)
    # the PLC program's heartbeat watchdog; None: what the cell declares for its PLC
    # (hardware.valve.watchdog_s), else the contract's 3 control periods, >= 20 ms
    watchdog_s: float | None = Field(None, ge=0.005, le=10)
    scan_period_s: float = Field(0.001, ge=1e-4, le=0.1)  # host clock
    flow_time_constant_s: float = Field(0.05, gt=0, le=10)
    pressure_nominal_bar: float = Field(3.0, gt=0, le=400)
    pressure_time_constant_s: float = Field(0.1, gt=0, le=10)
    # the position monitor: fault 2 when the needle is not where it is driven this long
    # after its delay
    monitor_margin_s: float = Field(0.1, gt=0, le=5)
    # listen on this port instead of the one the cell names (0: an ephemeral port)
    port: int | None = Field(None, ge=0, le=65535)
    tls_cert: ConfigPath | None = None  # serve Modbus/TCP over TLS with this certificate
    tls_key: ConfigPath | None = None
    faults: list[FaultSpec] = []  # at_s after the program starts, as the PLC sees it

    @model_validator(mode="after")
    def _check(self) -> SimPlcOptions:
        check_faults(self.faults, PLC_FAULTS, "the simulated PLC")
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("tls_cert and tls_key go together")
        return self


def _field(device: Any, name: str, default=None):
    if isinstance(device, dict):
        return device.get(name, default)
    return getattr(device, name, default)


class Simulator:
    """The simulated-device plugin for ``modbus-plc`` (:class:`stack.hal.simulated.Simulator`)."""

    Options: ClassVar[type[SimPlcOptions]] = SimPlcOptions
    faults: ClassVar[frozenset[FaultKind]] = PLC_FAULTS

    @classmethod
    def check(cls, device: Any, settings: SimPlcOptions | None) -> None:
        """The device entry can be served: TCP or TLS, a register map the PLC can be
        programmed with (one-line ValueError otherwise)."""
        _program_map(device)

    @classmethod
    def check_served(cls, device: Any) -> None:
        """The entry can be served in another process (the virtual cell): TCP on loopback."""
        _program_map(device)
        if _field(device, "transport", "tcp") != "tcp":
            raise ValueError("transport: the simulated PLC serves Modbus TCP (transport: tcp)")
        host = str(_field(device, "host", "127.0.0.1"))
        if not _loopback(host):
            raise ValueError(
                f"host: {host} is not a loopback address; the simulated PLC serves on "
                "127.0.0.1 only"
            )

    @classmethod
    def ephemeral(cls, device: Any) -> bool:
        """The entry leaves the port to the device (0): ask it where it listens."""
        return int(_field(device, "port", 502)) == 0

    @classmethod
    def served_entry(cls, device: Any, endpoints: dict) -> dict:
        """What the stack's entry needs to reach the device that :meth:`create` started."""
        return {"port": endpoints["modbus"]["port"]}

    @classmethod
    def create(cls, device: Any, settings: SimPlcOptions | None, context) -> SimulatedPlc:
        """The PLC the cell's ``device`` entry (``hardware.valve`` of driver modbus-plc)
        reaches: its register map, device id and port (on loopback), the gun's valve."""
        s = settings or SimPlcOptions()
        plc_map = _program_map(device)
        gun = getattr(context.robot, "gun", None)
        period = float(context.control_period_s)
        watchdog = s.watchdog_s or _field(device, "watchdog_s") or contract_watchdog_s(period)
        port = int(_field(device, "port", 0)) if s.port is None else s.port
        return SimulatedPlc(
            plc_map,
            valve_open_delay_s=_delay(s.valve_open_delay_s, gun, "valve_open_delay_s", 0.06),
            valve_close_delay_s=_delay(s.valve_close_delay_s, gun, "valve_close_delay_s", 0.04),
            watchdog_s=watchdog,
            control_period_s=period,
            device_id=int(_field(device, "device_id", 1)),
            listen=(str(_field(device, "host", "127.0.0.1")), port),
            clock=context.clock,
            scan_period_s=s.scan_period_s,
            flow_time_constant_s=s.flow_time_constant_s,
            pressure_nominal_bar=s.pressure_nominal_bar,
            pressure_time_constant_s=s.pressure_time_constant_s,
            monitor_margin_s=s.monitor_margin_s,
            faults=[*s.faults, *getattr(context, "faults", [])],
            tls=(s.tls_cert, s.tls_key) if s.tls_cert else None,
        )


def _program_map(device: Any) -> PlcMap:
    if _field(device, "transport", "tcp") == "rtu":
        raise ValueError("the simulated PLC serves Modbus TCP (or TLS), not RTU")
    raw = _field(device, "register_map")
    if raw is None:
        raise ValueError("the device entry has no register_map")
    if hasattr(raw, "model_dump"):
        raw = raw.model_dump(mode="json", exclude_none=True)
    return PlcMap.parse(raw, "register_map")


def _delay(value: float | None, gun, key: str, default: float) -> float:
    if value is not None:
        return value
    return float(getattr(gun, key, default)) if gun is not None else default
