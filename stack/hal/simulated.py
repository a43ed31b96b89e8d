"""Simulated devices: plugins of their own that stand in for a real device on its real
transport (python-can's ``virtual`` is an interface of its own; ros2_control's
``mock_components`` a plugin apart from the drivers).

A simulated device attaches to the bus or the TCP port exactly as the real device would
(a CiA 402 drive answering on its node id, a PLC serving its register map on a port), knows
only the wire protocol and its contract (CiA 301/402, docs/plc.md) — never the stack's driver
— and stages its own faults (the shared vocabulary, :mod:`stack.hal.faults`). The production
driver cannot tell it from the real device. Simulated devices are found like drivers: by the
name of the driver whose device they stand in for, built-ins merged with the
``spraystack.simulated_devices`` entry-point group::

    [project.entry-points."spraystack.simulated_devices"]
    canopen-402 = "drivers.sim_cia402:Simulator"   # a class following :class:`Simulator`

Who hosts them: the virtual cell (its own process, wall clock) and, for commissioning in one
process, ``spraystack run`` on a cell whose ``simulated:`` section names a role; the tests.
"""

from __future__ import annotations

import functools
import importlib
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, ClassVar, Literal, Protocol, runtime_checkable

import numpy as np

from stack.errors import ConfigError
from stack.hal.faults import FaultKind, FaultSpec

GROUP = "spraystack.simulated_devices"

#: built-in simulators (driver name -> ``module:class``); entry points take precedence
BUILTIN_SIMULATORS: dict[str, str] = {}


@runtime_checkable
class PlantAxes(Protocol):
    """The simulated mechanics a simulated drive moves (the Drake arm of the virtual cell or
    of the drake-sim driver): per joint, in radians, as a motor shaft would see it."""

    joint_names: tuple[str, ...]

    def positions(self) -> np.ndarray: ...

    def velocities(self) -> np.ndarray: ...

    def command(self, positions: np.ndarray, velocities: np.ndarray, powered: np.ndarray) -> None:
        """This SYNC's targets; ``powered``: which drives are in OPERATION ENABLED."""


@dataclass
class SimulationContext:
    """What a simulated device may know of the cell beyond the wire: the robot's joints and
    limits (as the drive's own parameters would hold them), the control period the bus runs
    at, which clock it runs on, and the mechanics it moves or the paint it lets flow."""

    robot: Any  # stack.motion.robot.RobotDescription
    control_period_s: float = 0.004
    clock: Literal["host", "external"] = "host"  # external: stepped by the host (lock-step)
    plant: PlantAxes | None = None
    initial_q: np.ndarray | None = None
    log_dir: Path | None = None
    faults: list[FaultSpec] = field(default_factory=list)


@runtime_checkable
class SimulatedDevice(Protocol):
    """A device standing in for a real one, attached to its transport."""

    def start(self) -> dict:
        """Attach to the transport (boot-up on the bus, listen on the port); the endpoints
        as JSON (``{"host": ..., "port": ...}``)."""

    def step(self, t: float) -> None:
        """Lock-step (``clock: external``): answer what arrived and advance to device time
        ``t``. A free-running device (host clock) ignores it."""

    def inject(self, fault: FaultSpec) -> str:
        """Stage a fault now; what was done, in words (ValueError for a kind it cannot
        stage)."""

    def clear(self, kind: FaultKind, joint: str | None = None) -> str:
        """Undo a staged fault that a real device would recover from (a pressed E-stop
        released); what was done."""

    def received(self) -> list[dict]:
        """What the device was sent that a real device would act on, in order (commands,
        set-points, state requests): what a test checks at every ending of a program."""

    def close(self) -> None: ...


class Simulator(Protocol):
    """A simulated-device plugin: its settings model and its factory."""

    #: the device's own settings (``simulated.<role>:`` / ``virtual_cell.devices.<role>:``)
    Options: ClassVar[type]
    #: the fault kinds it stages
    faults: ClassVar[frozenset[FaultKind]]

    @classmethod
    def create(cls, device: Any, settings: Any, context: SimulationContext) -> SimulatedDevice:
        """The simulated device for ``device`` (the driver's options entry, the transport
        as the stack will reach it) with ``settings`` (its ``Options``)."""


@functools.cache
def registered_simulators() -> dict[str, str]:
    found = dict(BUILTIN_SIMULATORS)
    for ep in entry_points(group=GROUP):
        found[ep.name] = ep.value
    return found


def simulator_for(driver: str, where: str = "simulated") -> type:
    """The simulator plugin standing in for ``driver``'s device (one-line ConfigError)."""
    found = registered_simulators()
    if driver not in found:
        known = ", ".join(sorted(found)) or "none"
        raise ConfigError(f"{where}: no simulated device for driver {driver!r} (known: {known})")
    module_name, _, attr = found[driver].partition(":")
    try:
        return getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(
            f"{where}: simulated device for {driver!r} ({found[driver]}) cannot be loaded: {exc}"
        ) from None
