"""Hardware abstraction layer: one small lifecycle for every backend (ros2_control style).

    UNCONFIGURED --configure()--> INACTIVE --activate()--> ACTIVE --deactivate()--> INACTIVE
                any state --(fault)--> FAULT --reset()--> INACTIVE

Per control cycle the executor calls ``read()`` on every interface, then ``write()`` on the
arm and valve, then ``backend.cycle(period)`` (a simulator steps its physics there; a fieldbus
backend sends its SYNC / flushes its frames). Calls inside the control loop never raise for
device trouble: they return a :class:`Result` and the interfaces report ``fault`` in their
state, so the executor decides how to stop. Exceptions are for programming errors only.

Designed for the backends that exist and the ones that come: a Drake-simulated cell
(``stack.sim``), CiA 402 drives in cyclic synchronous position mode over CAN and a spray
valve / pump / E-stop on a PLC polled over Modbus TCP (``drivers``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np


class Lifecycle(StrEnum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FAULT = "fault"


@dataclass(frozen=True)
class Result:
    """Outcome of a HAL call: ``ok`` or an error message naming the device."""

    ok: bool = True
    error: str = ""

    @classmethod
    def fail(cls, error: str) -> Result:
        return cls(False, error)

    def __bool__(self) -> bool:
        return self.ok


OK = Result()


@dataclass(frozen=True)
class JointLimits:
    lower: np.ndarray  # rad
    upper: np.ndarray  # rad
    velocity: np.ndarray  # rad/s
    acceleration: np.ndarray  # rad/s²


@dataclass(frozen=True)
class ArmState:
    """Measured joint state; ``enabled`` = drives powered and following set-points."""

    positions: np.ndarray  # rad
    velocities: np.ndarray  # rad/s
    enabled: bool
    fault: str | None = None  # device fault text, None when healthy


@dataclass(frozen=True)
class ValveState:
    """What the valve reports: the command it holds and whether paint actually flows.

    The reported ``open`` lags the command by the valve's real opening / closing delay.
    """

    commanded_open: bool
    open: bool
    flow_setpoint: float | None = None  # fraction of full flow, if the valve has one
    atomising_air_setpoint: float | None = None  # fraction, if it has one
    fault: str | None = None


@dataclass(frozen=True)
class CellInputs:
    """Safety inputs of the cell. All True/False as wired: ``estop_pressed`` True = stop."""

    estop_pressed: bool
    door_closed: bool
    paint_pressure_ok: bool
    fault: str | None = None  # e.g. lost connection to the PLC

    def interlock_problem(self) -> str | None:
        if self.fault:
            return f"cell I/O: {self.fault}"
        if self.estop_pressed:
            return "E-stop pressed"
        if not self.door_closed:
            return "interlock: booth door open"
        if not self.paint_pressure_ok:
            return "interlock: paint pressure low"
        return None


class Component:
    """Lifecycle shared by every interface and by the backend."""

    state: Lifecycle = Lifecycle.UNCONFIGURED

    def configure(self) -> Result:
        self.state = Lifecycle.INACTIVE
        return OK

    def activate(self) -> Result:
        if self.state is not Lifecycle.INACTIVE:
            return Result.fail(f"{type(self).__name__}: cannot activate from {self.state}")
        self.state = Lifecycle.ACTIVE
        return OK

    def deactivate(self) -> Result:
        if self.state is Lifecycle.ACTIVE:
            self.state = Lifecycle.INACTIVE
        return OK

    def reset(self) -> Result:
        """Clear a fault (the cause must be gone); back to INACTIVE."""
        self.state = Lifecycle.INACTIVE
        return OK


class ArmInterface(Component, ABC):
    """Position-controlled arm (CSP drives or a simulated PD + inverse-dynamics loop)."""

    @property
    @abstractmethod
    def joint_names(self) -> tuple[str, ...]: ...

    @property
    @abstractmethod
    def limits(self) -> JointLimits: ...

    @abstractmethod
    def read(self) -> ArmState: ...

    @abstractmethod
    def write(self, positions: np.ndarray, velocities: np.ndarray | None = None) -> Result:
        """Set-point for this cycle (rad; optional velocity feed-forward, rad/s)."""

    @abstractmethod
    def enable(self) -> Result: ...

    @abstractmethod
    def disable(self) -> Result:
        """Remove torque (drives to 'switched on' / brake). Must work in any state."""


class ValveInterface(Component, ABC):
    @abstractmethod
    def read(self) -> ValveState: ...

    @abstractmethod
    def write(self, open_: bool) -> Result: ...

    def set_flow(self, flow: float | None = None, atomising_air: float | None = None) -> Result:
        return Result.fail(f"{type(self).__name__}: no flow / atomising-air set-points")


class CellIOInterface(Component, ABC):
    @abstractmethod
    def read(self) -> CellInputs: ...


@dataclass
class Backend(Component):
    """One cell: an arm, a spray valve and the cell I/O, cycled together."""

    name: str = "backend"
    arm: ArmInterface | None = None
    valve: ValveInterface | None = None
    io: CellIOInterface | None = None
    robot_id: dict = field(default_factory=dict)  # {"name", "urdf_sha256"} of the arm model
    cell_id: dict = field(default_factory=dict)  # what cell this is (name, config hash)

    def parts(self) -> tuple[Component, ...]:
        return tuple(p for p in (self.arm, self.valve, self.io) if p is not None)

    def configure(self) -> Result:
        for part in self.parts():
            result = part.configure()
            if not result:
                self.state = Lifecycle.FAULT
                return result
        self.state = Lifecycle.INACTIVE
        return OK

    def activate(self) -> Result:
        for part in self.parts():
            result = part.activate()
            if not result:
                self.state = Lifecycle.FAULT
                return result
        self.state = Lifecycle.ACTIVE
        return OK

    def deactivate(self) -> Result:
        errors = [r.error for r in (p.deactivate() for p in self.parts()) if not r]
        self.state = Lifecycle.INACTIVE
        return Result.fail("; ".join(errors)) if errors else OK

    def cycle(self, period_s: float) -> Result:
        """Advance one control period (simulators step; real hardware: bus SYNC / no-op)."""
        return OK

    def close(self) -> None:
        """Release resources (bus handles, sockets, simulator). Idempotent."""

    @property
    def simulated_time_s(self) -> float | None:
        """Simulation time if this backend owns time (None for real hardware)."""
        return None
