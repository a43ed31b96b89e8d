"""Hardware abstraction layer: one small, guarded lifecycle for every driver (ros2_control).

    UNCONFIGURED --configure--> INACTIVE --activate--> ACTIVE --deactivate--> INACTIVE
    INACTIVE --cleanup--> UNCONFIGURED      any --error(reason)--> FAULT --reset--> INACTIVE
    any --close()--> FINALIZED (idempotent)

:class:`Component` runs the transitions and refuses the ones the diagram has not got; a
driver only fills in the hooks (``_on_configure`` ... ``_on_error``) and never sets ``state``.

Per control cycle the executor calls ``read(t, period)`` on the arm, the valve and the cell
I/O, checks, then ``write(t, period, ...)`` on the arm and the valve, then
``backend.cycle(t, period)`` (a simulator steps its physics; a CAN master sends SYNC).
**None of these calls may block on a network**: they work on the latest snapshot a driver
holds and queue what is to be sent. Device trouble is never an exception inside the loop:
it is a failed :class:`Result` or a ``fault`` text in a state, and the executor decides how to
stop. ``enable()`` / ``disable()`` are requests: the executor cycles until
``ArmState.enabled`` follows (a CiA 402 drive needs several SYNCs to get there).

A cell is composed from drivers (:class:`CellBackend`): the arm on one (drake-sim, CAN
drives), the valve and cell I/O on another (drake-sim, a PLC); see docs/hal.md.
"""

from __future__ import annotations

import contextlib
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np


class Lifecycle(StrEnum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FAULT = "fault"
    FINALIZED = "finalized"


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
    """Measured joint state; ``enabled`` = drives powered and following set-points.

    ``age_s``: how old the measurement is (a TPDO from an earlier SYNC); 0 for a simulator.
    """

    positions: np.ndarray  # rad
    velocities: np.ndarray  # rad/s
    enabled: bool
    fault: str | None = None  # device fault text, None when healthy
    age_s: float = 0.0


@dataclass(frozen=True)
class ValveState:
    """What the valve reports: the command it holds and whether paint actually flows.

    The reported ``open`` lags the command by the valve's real opening / closing delay.
    ``age_s``: age of the feedback (a PLC snapshot); 0 for a simulator.
    """

    commanded_open: bool
    open: bool
    flow_setpoint: float | None = None  # fraction of full flow, if the valve has one
    atomising_air_setpoint: float | None = None  # fraction, if it has one
    fault: str | None = None
    age_s: float = 0.0
    fan_air_setpoint: float | None = None  # fraction, if it has one


@dataclass(frozen=True)
class CellInputs:
    """Safety inputs of the cell. All True/False as wired: ``estop_pressed`` True = stop."""

    estop_pressed: bool
    door_closed: bool
    paint_pressure_ok: bool
    fault: str | None = None  # e.g. lost connection to the PLC
    age_s: float = 0.0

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


def first_line(exc: BaseException) -> str:
    """An exception as one line (its first), for fault texts."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


# Allowed transitions: method -> (states it may start from, state on success).
_TRANSITIONS: dict[str, tuple[frozenset[Lifecycle], Lifecycle]] = {
    "configure": (frozenset({Lifecycle.UNCONFIGURED}), Lifecycle.INACTIVE),
    "activate": (frozenset({Lifecycle.INACTIVE}), Lifecycle.ACTIVE),
    "deactivate": (frozenset({Lifecycle.ACTIVE}), Lifecycle.INACTIVE),
    "cleanup": (frozenset({Lifecycle.INACTIVE}), Lifecycle.UNCONFIGURED),
    # reset clears a device fault: FAULT -> INACTIVE; INACTIVE / ACTIVE stay where they are
    # (a CiA 402 fault reset of an active drive)
    "reset": (
        frozenset({Lifecycle.FAULT, Lifecycle.INACTIVE, Lifecycle.ACTIVE}),
        Lifecycle.INACTIVE,
    ),
}


class Component:
    """The lifecycle shared by every interface and every backend.

    Subclasses implement the hooks; each returns ``None`` / ``OK`` or a failed
    :class:`Result`. A failed hook, or one that raises, sends the component to FAULT through
    :meth:`error` (which runs ``_on_error``, the fail-safe), and the failure is returned.
    """

    _state: Lifecycle = Lifecycle.UNCONFIGURED

    @property
    def state(self) -> Lifecycle:
        return self._state

    @property
    def label(self) -> str:
        return type(self).__name__

    def _transition(self, name: str) -> Result:
        sources, target = _TRANSITIONS[name]
        if self._state not in sources:
            return Result.fail(f"{self.label}: cannot {name} from {self._state}")
        try:
            result = getattr(self, f"_on_{name}")()
        except Exception as exc:  # a driver bug or a device that raised: fail safe
            result = Result.fail(f"{self.label}: {name} failed: {first_line(exc)}")
        result = OK if result is None else result
        if result:
            if name != "reset" or self._state is Lifecycle.FAULT:
                self._state = target
        else:
            self.error(result.error)
        return result

    def configure(self) -> Result:
        return self._transition("configure")

    def activate(self) -> Result:
        return self._transition("activate")

    def deactivate(self) -> Result:
        return self._transition("deactivate")

    def cleanup(self) -> Result:
        return self._transition("cleanup")

    def reset(self) -> Result:
        """Clear a fault (the cause must be gone); back to INACTIVE."""
        return self._transition("reset")

    def error(self, reason: str) -> None:
        """Any state -> FAULT, running the fail-safe hook. Never raises."""
        if self._state is Lifecycle.FINALIZED:
            return
        self._state = Lifecycle.FAULT
        with contextlib.suppress(Exception):
            self._on_error(reason)

    def close(self) -> None:
        """Release everything (sockets, bus handles, threads, simulator). Idempotent."""
        if self._state is Lifecycle.FINALIZED:
            return
        try:
            self._on_close()
        finally:
            self._state = Lifecycle.FINALIZED

    # hooks ----------------------------------------------------------------------------
    def _on_configure(self) -> Result | None:
        return None

    def _on_activate(self) -> Result | None:
        return None

    def _on_deactivate(self) -> Result | None:
        return None

    def _on_cleanup(self) -> Result | None:
        return None

    def _on_reset(self) -> Result | None:
        return None

    def _on_error(self, reason: str) -> None:
        """The fail-safe of this device (valve off, quick stop, brakes on)."""

    def _on_close(self) -> None:
        return None


class ArmInterface(Component, ABC):
    """Position-controlled arm (CSP drives, or a simulated PD + inverse-dynamics loop)."""

    @property
    @abstractmethod
    def joint_names(self) -> tuple[str, ...]: ...

    @property
    @abstractmethod
    def limits(self) -> JointLimits: ...

    @abstractmethod
    def read(self, t: float | None = None, period: float | None = None) -> ArmState:
        """The latest measured state (non-blocking). ``t``/``period``: the cycle, if any."""

    @abstractmethod
    def write(
        self, t: float, period: float, positions: np.ndarray, velocities: np.ndarray | None = None
    ) -> Result:
        """This cycle's set-point (rad; optional velocity feed-forward, rad/s). Non-blocking."""

    @abstractmethod
    def enable(self) -> Result:
        """Request the drives to follow set-points; ``ArmState.enabled`` confirms it (cycles)."""

    @abstractmethod
    def disable(self) -> Result:
        """Request torque off (quick stop, then brakes); accepted in any state."""


class ValveInterface(Component, ABC):
    @abstractmethod
    def read(self, t: float | None = None, period: float | None = None) -> ValveState: ...

    @abstractmethod
    def write(self, t: float, period: float, open_: bool) -> Result:
        """The command held this cycle (called every cycle; a driver may send on change)."""

    def set_flow(
        self,
        flow: float | None = None,
        atomising_air: float | None = None,
        fan_air: float | None = None,
    ) -> Result:
        """The paint flow and air set-points of the program (fractions of full scale; None:
        leave as is), sent before the valve opens."""
        return Result.fail(f"{self.label}: no flow / air set-points")

    @property
    def command_lead_s(self) -> float:
        """How much earlier than planned the executor sends valve commands, to make up for a
        link latency the driver measured (a PLC round trip); 0 for a local valve."""
        return 0.0


class CellIOInterface(Component, ABC):
    @abstractmethod
    def read(self, t: float | None = None, period: float | None = None) -> CellInputs: ...


ROLES = ("arm", "valve", "io")


@dataclass
class DriverContext:
    """What a driver may need from the cell beyond its own options (SI units)."""

    robot: Any  # stack.motion.robot.RobotDescription
    control_period_s: float = 0.004
    base_pose: Any = None
    workpiece: Any = None  # stack.surface.workpiece.Workpiece (simulators)
    deposition_model: Any = None
    film_points: np.ndarray | None = None
    film_normals: np.ndarray | None = None
    cell_id: dict = field(default_factory=dict)
    initial_q: np.ndarray | None = None
    log_dir: Path | None = None
    simulated_time: bool = True  # False when the executor runs in real time
    replay: bool = True  # a simulator may record a replay
    # roles whose device a simulated device stands in for on the simulated clock (hosted
    # by stack.hal.simulated): a driver that refuses a real device in lock-step allows it
    simulated_roles: frozenset[str] = frozenset()

    @property
    def lock_step(self) -> bool:
        """The executor cycles back to back on its own clock (each cycle one control
        period), not on the wall clock: what a fieldbus driver times its supervision by."""
        return self.simulated_time


class Backend(Component):
    """A driver: one device connection (a simulator, a CAN bus, a PLC link) that provides
    some of the cell's interfaces. A driver module defines one subclass with ``driver_name``,
    ``provides``, ``Options`` (a pydantic model of its config keys) and ``create``."""

    driver_name: ClassVar[str] = ""
    provides: ClassVar[frozenset[str]] = frozenset(ROLES)
    Options: ClassVar[Any] = None

    def __init__(
        self,
        name: str = "backend",
        arm: ArmInterface | None = None,
        valve: ValveInterface | None = None,
        io: CellIOInterface | None = None,
        robot_id: dict | None = None,
        cell_id: dict | None = None,
    ):
        self.name = name
        self.arm, self.valve, self.io = arm, valve, io
        self.robot_id = dict(robot_id or {})  # {"name", "urdf_sha256"} of the arm model
        self.cell_id = dict(cell_id or {})  # what cell this is (name, config hash)

    @classmethod
    def create(cls, options: Any, context: DriverContext) -> Backend:
        """A driver built from its typed options (not configured yet)."""
        raise NotImplementedError(f"driver {cls.driver_name or cls.__name__} has no create()")

    @property
    def label(self) -> str:
        return self.name

    def parts(self) -> tuple[Component, ...]:
        return tuple(p for p in (self.arm, self.valve, self.io) if p is not None)

    # The parts follow the backend: configure / activate them after the backend's own hook,
    # deactivate them before it.
    def _on_configure(self) -> Result | None:
        r = self._configure_device()
        if r is not None and not r:
            return r
        return _each(self.parts(), "configure")

    def _on_activate(self) -> Result | None:
        r = self._activate_device()
        if r is not None and not r:
            return r
        return _each(self.parts(), "activate")

    def _on_deactivate(self) -> Result | None:
        errors = [r.error for r in (p.deactivate() for p in self.parts()) if not r]
        r = self._deactivate_device()
        if r is not None and not r:
            errors.append(r.error)
        return Result.fail("; ".join(errors)) if errors else OK

    def _on_cleanup(self) -> Result | None:
        r = _each(self.parts(), "cleanup")
        return r if not r else self._cleanup_device()

    def _on_reset(self) -> Result | None:
        r = self._reset_device()
        if r is not None and not r:
            return r
        for part in self.parts():
            r = part.reset()
            if not r:
                return r
        return OK

    def _on_error(self, reason: str) -> None:
        self._fail_safe(reason)
        for part in self.parts():
            part.error(reason)

    def _on_close(self) -> None:
        try:
            self._close_device()
        finally:
            for part in self.parts():
                with contextlib.suppress(Exception):
                    part.close()

    # device hooks a driver fills in (the parts' own hooks run too) ----------------------
    def _configure_device(self) -> Result | None:
        return None

    def _activate_device(self) -> Result | None:
        return None

    def _deactivate_device(self) -> Result | None:
        return None

    def _cleanup_device(self) -> Result | None:
        return None

    def _reset_device(self) -> Result | None:
        return None

    def _fail_safe(self, reason: str) -> None:
        """Put the device in its safe state (valve shut, drives halted). Must not raise."""

    def _close_device(self) -> None:
        return None

    # cycle ------------------------------------------------------------------------------
    def cycle(self, t: float, period: float) -> Result:
        """Advance one control period: simulators step, a CAN master sends SYNC. Non-blocking."""
        return OK

    def bind(self, cell: CellBackend) -> None:
        """Called once when the cell is composed: a driver may keep ``cell`` to read a
        sibling's interface (a simulated arm reads the real valve state to lay paint)."""

    def run_report(self) -> dict:
        """Driver figures for ``run.json`` (bus statistics, round trips); JSON-serialisable."""
        return {}

    @property
    def simulated_time_s(self) -> float | None:
        """Simulation time if this driver owns time (None for real hardware)."""
        return None

    def __enter__(self) -> Backend:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _each(parts, method: str) -> Result:
    for part in parts:
        r = getattr(part, method)()
        if not r:
            return r
    return OK


class CellBackend(Backend):
    """One cell composed of drivers, each providing some roles; what the executor sees.

    ``drivers`` maps a role to its driver; one driver may serve several roles (then it is
    configured, cycled and closed once). Order: configure / activate the valve and I/O
    drivers first (the valve is shut before the arm can move), the arm last; deactivate the
    arm first.
    """

    def __init__(self, drivers: dict[str, Backend], name: str | None = None):
        missing = [r for r in ROLES if r not in drivers]
        if missing:
            raise ValueError(f"cell needs a driver for {', '.join(missing)}")
        unique: list[Backend] = []
        for role in ("valve", "io", "arm"):
            d = drivers[role]
            if role not in d.provides:
                raise ValueError(f"driver {d.name} does not provide the {role}")
            if all(d is not u for u in unique):
                unique.append(d)
        self.drivers = unique
        self.roles = dict(drivers)
        arm = drivers["arm"]
        super().__init__(
            name=name or "+".join(dict.fromkeys(d.name for d in (arm, *unique))),
            arm=arm.arm,
            valve=drivers["valve"].valve,
            io=drivers["io"].io,
            robot_id=arm.robot_id,
            cell_id=arm.cell_id,
        )
        for d in unique:
            d.bind(self)
        #: called as ``listener(t, period)`` after every cycle of the drivers (a host of
        #: simulated devices stepping them in lock-step)
        self.cycle_listeners: list[Callable[[float, float], None]] = []

    def parts(self) -> tuple[Component, ...]:
        return ()  # the drivers own their parts

    def _configure_device(self) -> Result | None:
        return _each(self.drivers, "configure")

    def _activate_device(self) -> Result | None:
        return _each(self.drivers, "activate")

    def _deactivate_device(self) -> Result | None:
        errors = [r.error for d in reversed(self.drivers) if not (r := d.deactivate())]
        return Result.fail("; ".join(errors)) if errors else OK

    def _cleanup_device(self) -> Result | None:
        return _each(self.drivers, "cleanup")

    def _reset_device(self) -> Result | None:
        for d in self.drivers:
            if d.state is Lifecycle.FAULT:
                r = d.reset()
                if not r:
                    return r
        return OK

    def _fail_safe(self, reason: str) -> None:
        for d in self.drivers:  # valve driver first
            d.error(reason)

    def _close_device(self) -> None:
        for d in reversed(self.drivers):
            with contextlib.suppress(Exception):
                d.close()

    def cycle(self, t: float, period: float) -> Result:
        if self.state is not Lifecycle.ACTIVE:
            return Result.fail(f"{self.name}: cannot cycle while {self.state}")
        errors = []
        for d in (self.roles["arm"], *[d for d in self.drivers if d is not self.roles["arm"]]):
            r = d.cycle(t, period)
            if not r:
                errors.append(r.error)
        for listener in self.cycle_listeners:
            listener(t, period)
        return Result.fail("; ".join(errors)) if errors else OK

    def capability(self, protocol: type) -> Any | None:
        """The first driver implementing ``protocol`` (e.g. :class:`SimulatedCell`), or None."""
        for d in (self.roles["arm"], *self.drivers):
            if isinstance(d, protocol):
                return d
        return None

    def run_report(self) -> dict:
        out: dict = {}
        for d in self.drivers:
            report = d.run_report()
            if report:
                out[d.name] = report
        return out

    @property
    def simulated_time_s(self) -> float | None:
        for d in (self.roles["arm"], *self.drivers):
            if d.simulated_time_s is not None:
                return d.simulated_time_s
        return None


@runtime_checkable
class SimulatedCell(Protocol):
    """What only a simulator can tell: the film it laid, drive-side tracking, a replay.

    ``spraystack run`` reports these when some driver of the cell implements them."""

    def film_um(self) -> np.ndarray | None: ...

    def simulated_spray_time_s(self) -> float: ...

    def tracking(self) -> dict: ...

    def save_replay(
        self,
        path: str | Path,
        film_um: np.ndarray | None = None,
        target_um: float | None = None,
        tolerance_um: float | None = None,
    ) -> Path | None: ...
