"""Today's simulated PLC (:mod:`.plc_sim`) behind the simulated-device contract
(:mod:`stack.hal.simulated`), registered as the ``modbus-plc`` simulated device so the
virtual cell finds it through the registry. A bridge only, until ``drivers/sim_plc`` (the
simulated PLC as a plugin of its own) replaces it and its entry point.

Its settings are still the driver entry's ``plc:`` section (today's home of them); it serves
the entry's Modbus TCP address on the wall clock, stages the PLC's cell-input and link faults
and plays the production line's side of the handshake.
"""

from __future__ import annotations

from typing import Any, ClassVar

from stack.errors import ConfigError
from stack.hal.faults import FaultKind, FaultSpec
from stack.options import Options

#: the shared vocabulary -> today's simulated PLC's own fault names
_KINDS = {
    FaultKind.ESTOP: "estop",
    FaultKind.DOOR_OPEN: "door_open",
    FaultKind.PRESSURE_DROP: "pressure_drop",
    FaultKind.PLC_LINK_DROP: "drop_connection",
    FaultKind.PLC_KILL: "kill",
}
_CLEARABLE = frozenset({FaultKind.ESTOP, FaultKind.DOOR_OPEN, FaultKind.PRESSURE_DROP})


class BridgeOptions(Options):
    """No settings of its own yet (the entry's ``plc:`` section holds them)."""


class Simulator:
    Options: ClassVar[type[BridgeOptions]] = BridgeOptions
    faults: ClassVar[frozenset[FaultKind]] = frozenset(_KINDS)

    @classmethod
    def check(cls, device: Any, settings: Any) -> None:
        return None

    @classmethod
    def check_served(cls, device: Any) -> None:
        from drivers.canbus.loopback import is_loopback_host

        if device.simulate:
            raise ValueError(
                "simulate: true (a PLC simulated inside the stack); the virtual cell stands "
                "for a real PLC: remove it"
            )
        if device.transport != "tcp":
            raise ValueError("transport: the simulated PLC serves Modbus TCP (transport: tcp)")
        if not is_loopback_host(device.host):
            raise ValueError(
                f"host: {device.host} is not a loopback address; the virtual cell serves its "
                "PLC on 127.0.0.1 only"
            )

    @classmethod
    def ephemeral(cls, device: Any) -> bool:
        return device.port == 0

    @classmethod
    def served_entry(cls, device: Any, endpoints: dict) -> dict:
        return {"port": endpoints["modbus"]["port"]}

    @classmethod
    def create(cls, device: Any, settings: Any, context: Any) -> BridgedPlc:
        return BridgedPlc(device, context)


class BridgedPlc:
    """The simulated PLC serving ``device``'s register map on its host / port."""

    def __init__(self, device: Any, context: Any):
        from .plc_sim import SimulatedPlc, watchdog_time_s

        self.device = device
        gun = context.robot.gun
        self.watchdog_s = watchdog_time_s(context.control_period_s, device.watchdog_s)
        self.plc = SimulatedPlc(
            device.register_map,
            device.plc.model_copy(update={"watchdog_s": self.watchdog_s, "faults": []}),
            control_period_s=context.control_period_s,
            device_id=device.device_id,
            gun_open_delay_s=gun.valve_open_delay_s,
            gun_close_delay_s=gun.valve_close_delay_s,
            clock="host",
            listen=(device.host, device.port),
        )

    def start(self) -> dict:
        d = self.device
        try:
            host, port = self.plc.start()
        except RuntimeError as exc:
            raise ConfigError(f"PLC on {d.host}:{d.port}: {exc}") from None
        return {
            "modbus": {"host": host, "port": port, "device_id": d.device_id},
            "plc_watchdog_s": self.watchdog_s,
        }

    def step(self, t: float) -> None:
        return None

    def run_free(self) -> None:
        return None

    def inject(self, fault: FaultSpec) -> str:
        if fault.kind not in _KINDS:
            raise ValueError(f"{fault.kind.value}: the simulated PLC cannot stage it")
        params = (
            {"pressure_bar": fault.pressure_bar} if fault.kind is FaultKind.PRESSURE_DROP else {}
        )
        self.plc.inject(_KINDS[fault.kind], **params)
        return fault.kind.value

    def clear(self, kind: FaultKind, joint=None) -> str:
        if kind not in _CLEARABLE:
            raise ValueError(
                f"clear: {kind.value!r} cannot be cleared (estop, door_open, pressure_drop, "
                "heartbeat_loss, drive_silent)"
            )
        self.plc.clear(_KINDS[kind])
        return kind.value

    def received(self) -> list[dict]:
        return []

    def status(self) -> dict:
        prog = self.plc.program
        return {
            "plc": {
                "ready": prog.ready,
                "valve_flowing": prog.paint_flowing,
                "estop_pressed": prog.estop_pressed,
                "door_closed": prog.door_closed,
                "pressure_bar": prog.pressure_bar,
                "fault_code": prog.fault_code,
                "watchdog_trips_s": prog.watchdog_trips,
                "requests": self.plc.requests,
                "killed": self.plc.killed,
            }
        }

    def paint_flowing(self) -> bool:
        return self.plc.valve_flowing()

    # ------------------------------------------------------------------ the line
    def _point(self, section: str, name: str):
        return getattr(getattr(self.plc.register_map, section), name, None)

    def _read(self, section: str, name: str):
        p = self._point(section, name)
        if p is None:
            return None
        image = self.plc.program.image[p.table]
        return p.decode(image[p.address] if p.type == "bool" else [image[a] for a in p.span])

    def _write(self, name: str, value) -> None:
        p = self._point("feedback", name)
        if p is None:
            return
        raw = p.encode(value)
        image = self.plc.program.image[p.table]
        if p.type == "bool":
            image[p.address] = raw
        else:
            for a, r in zip(p.span, raw, strict=True):
                image[a] = r

    def set_line_inputs(self, part_present: bool, cycle_start: bool, operator_reset: bool) -> None:
        with self.plc.lock:
            self._write("part_present", part_present)
            self._write("cycle_start", cycle_start)
            self._write("operator_reset", operator_reset)

    def line_report(self) -> tuple[bool, int]:
        with self.plc.lock:
            done = bool(self._read("commands", "cycle_done"))
            return done, int(self._read("commands", "result_code") or 0) if done else 0

    def close(self) -> None:
        self.plc.stop()
