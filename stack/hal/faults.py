"""The one fault vocabulary: what can go wrong in a cell, by name, with the same fields on
every device that can stage it.

A fault is injected *inside* a device — the Drake-simulated cell, the fake driver, a simulated
CiA 402 drive, the simulated PLC, the virtual cell's control port — from device time ``at_s``
on, so the stack can only find out through its normal checks (following error, device fault
texts, cell inputs, a silent bus), exactly as on a real cell. Each device declares the kinds it
can stage (:func:`check_faults` refuses the others, naming the device); the stack itself never
reads a fault list.

Earlier spellings (``{type: EStop}``, ``heartbeat_stop``, ``door``, ...) are read as the names
below, so old cell files keep working.
"""

from __future__ import annotations

from collections.abc import Iterable
from enum import StrEnum
from typing import Any, Literal

from pydantic import Field, model_validator

from stack.options import Options


class FaultKind(StrEnum):
    # cell inputs (the safety chain and the paint supply)
    ESTOP = "estop"  # E-stop pressed / chain opened (stays so)
    DOOR_OPEN = "door_open"  # booth door opened
    PRESSURE_DROP = "pressure_drop"  # paint supply pressure falls to pressure_bar
    # the spray valve
    VALVE_STUCK_CLOSED = "valve_stuck_closed"  # does not open when commanded (still closes)
    VALVE_STUCK_OPEN = "valve_stuck_open"  # does not close when commanded
    # one axis / drive (``joint``)
    DRIVE_FAULT = "drive_fault"  # the drive faults (EMCY ``emcy_code``) and brakes
    JOINT_LAG = "joint_lag"  # a sluggish servo: first-order lag ``time_constant_s``
    JOINT_STICK = "joint_stick"  # the joint seizes
    HEARTBEAT_LOSS = "heartbeat_loss"  # the drive stops its heartbeat (still answers PDOs)
    DRIVE_SILENT = "drive_silent"  # the drive stops sending anything
    TPDO_DROP = "tpdo_drop"  # ``count`` TPDOs lost (None: all from at_s on)
    TPDO_LATE = "tpdo_late"  # TPDOs ``delay_cycles`` SYNCs late
    DRIVE_REBOOT = "drive_reboot"  # the drive resets (boot-up, pre-operational)
    # the CAN bus
    BUS_WRITE_ERROR = "bus_write_error"  # the master cannot send (TX full / bus-off)
    # the PLC link
    PLC_NO_ANSWER = "plc_no_answer"  # requests go unanswered
    PLC_SLOW_ANSWERS = "plc_slow_answers"  # every answer ``delay_s`` late
    PLC_EXCEPTION = "plc_exception"  # reads of ``table``/``address`` answer exception ``code``
    PLC_LINK_DROP = "plc_link_drop"  # the PLC closes every connection (keeps listening)
    PLC_KILL = "plc_kill"  # the PLC's Modbus server dies (its program keeps running)
    # the fake driver's own
    CYCLE_ERROR = "cycle_error"  # a backend cycle fails with ``text``


#: the names earlier cell files used, read as today's
ALIASES: dict[str, FaultKind] = {
    "EStop": FaultKind.ESTOP,
    "DoorOpen": FaultKind.DOOR_OPEN,
    "PaintPressureLow": FaultKind.PRESSURE_DROP,
    "ValveStuckClosed": FaultKind.VALVE_STUCK_CLOSED,
    "JointLag": FaultKind.JOINT_LAG,
    "JointStick": FaultKind.JOINT_STICK,
    "door": FaultKind.DOOR_OPEN,
    "pressure": FaultKind.PRESSURE_DROP,
    "drive": FaultKind.DRIVE_FAULT,
    "heartbeat_stop": FaultKind.HEARTBEAT_LOSS,
    "node_silent": FaultKind.DRIVE_SILENT,
    "reboot": FaultKind.DRIVE_REBOOT,
    "no_answer": FaultKind.PLC_NO_ANSWER,
    "slow_answers": FaultKind.PLC_SLOW_ANSWERS,
    "exception": FaultKind.PLC_EXCEPTION,
    "drop_connection": FaultKind.PLC_LINK_DROP,
    "kill": FaultKind.PLC_KILL,
}

#: kinds that name one axis (a drive fault may name none: the whole arm's drives, where a
#: device cannot fault one alone)
JOINT_FAULTS = frozenset(
    {
        FaultKind.JOINT_LAG,
        FaultKind.JOINT_STICK,
        FaultKind.HEARTBEAT_LOSS,
        FaultKind.DRIVE_SILENT,
        FaultKind.TPDO_DROP,
        FaultKind.TPDO_LATE,
        FaultKind.DRIVE_REBOOT,
    }
)


class FaultSpec(Options):
    """One staged fault. Fields a kind does not use keep their defaults."""

    kind: FaultKind
    at_s: float = Field(0.0, ge=0)  # device time it strikes (s)
    joint: str | int | None = None  # the axis (name, or index on a simulator)
    emcy_code: int = Field(0xFF00, ge=0, le=0xFFFF)  # drive_fault
    time_constant_s: float = Field(0.5, gt=0)  # joint_lag
    count: int | None = Field(None, ge=1)  # tpdo_drop
    delay_cycles: int = Field(3, ge=1)  # tpdo_late
    duration_s: float | None = Field(None, gt=0)  # bus_write_error (None: for good)
    delay_s: float = Field(0.05, gt=0, le=60)  # plc_slow_answers
    table: Literal["coil", "discrete_input", "holding_register", "input_register"] = (
        "input_register"  # plc_exception
    )
    address: int = Field(0, ge=0, le=65535)  # plc_exception
    code: Literal[1, 2, 3, 4, 5, 6, 8, 10, 11] = 4  # plc_exception: 4 = server device failure
    pressure_bar: float = Field(0.0, ge=0)  # pressure_drop: the pressure it falls to
    text: str = "injected fault"  # cycle_error

    @model_validator(mode="before")
    @classmethod
    def _old_spelling(cls, data: Any) -> Any:
        if isinstance(data, dict):
            data = dict(data)
            if "kind" not in data and "type" in data:
                data["kind"] = data.pop("type")
            kind = data.get("kind")
            if isinstance(kind, str) and kind in ALIASES:
                data["kind"] = ALIASES[kind].value
        return data

    @model_validator(mode="after")
    def _joint(self) -> FaultSpec:
        needs = self.kind in JOINT_FAULTS
        may = needs or self.kind is FaultKind.DRIVE_FAULT
        if needs and self.joint is None or not may and self.joint is not None:
            raise ValueError(f"fault {self.kind.value!r} {'needs' if needs else 'takes no'} joint")
        return self


def check_faults(faults: Iterable[FaultSpec], supported: Iterable[FaultKind], device: str) -> None:
    """Refuse a fault the device cannot stage (ValueError naming the device and what it can)."""
    can = set(supported)
    for i, f in enumerate(faults):
        if f.kind not in can:
            names = ", ".join(sorted(k.value for k in can))
            raise ValueError(
                f"fault {i} ({f.kind.value}): {device} cannot stage it (it stages: {names})"
            )
