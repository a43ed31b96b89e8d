"""Capabilities a driver (or its options) may offer beyond the lifecycle, declared here so
nothing is reached by ``hasattr``: the stack asks ``isinstance(x, Protocol)`` (a driver
class: ``issubclass``) and a driver author sees what exists to implement."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from stack.hal.checks import CheckContext, CheckItem
from stack.hal.interfaces import SimulatedCell


@runtime_checkable
class ControlPeriodConstraint(Protocol):
    """Driver options that constrain the control period (a simulator stepping a whole number
    of plant steps per period). Checked when the scenario is read and when a trajectory is
    loaded for a run."""

    def control_period_problem(self, period_s: float, key: str = "hardware") -> str | None:
        """Why ``period_s`` does not suit this device (a phrase after the period), or None."""


@runtime_checkable
class PlantAxes(Protocol):
    """The simulated mechanics a simulated drive moves (the Drake arm of the virtual cell or
    of the drake-sim driver): per joint, in radians, as a motor shaft would see it."""

    joint_names: tuple[str, ...]

    def positions(self) -> np.ndarray: ...

    def velocities(self) -> np.ndarray: ...

    def command(
        self,
        positions: np.ndarray,
        velocities: np.ndarray,
        powered: np.ndarray,
        at_sync: bool = True,
    ) -> None:
        """The drives' targets for the coming interpolation period (``at_sync``: at a SYNC,
        once per SYNC), or, between SYNCs, a drive whose power changed; ``powered``: which
        drives hold torque (the arm brakes unless all do)."""


@runtime_checkable
class PlantProvider(Protocol):
    """A driver whose simulated arm simulated drives may move (drake-sim serving the valve or
    the I/O of a cell whose arm is on simulated drives)."""

    def plant_axes(self) -> PlantAxes | None: ...


@runtime_checkable
class SimulatedValveState(Protocol):
    """A valve whose real paint flow a simulator may read (a simulated valve's needle, not
    the feedback a real PLC reports a scan later), so a film laid by a simulated arm follows
    the paint that really flowed."""

    def simulated_open(self, t: float) -> bool | None: ...


@runtime_checkable
class ValveFailSafe(Protocol):
    """A valve backed by something that closes it when the stack cannot (a PLC's heartbeat
    watchdog): what the safe-stop log names when a close is not confirmed."""

    def fail_safe(self) -> str:
        """What closes the valve, and within how long ("the PLC heartbeat watchdog closes
        it within 20 ms")."""


@runtime_checkable
class CommissioningChecks(Protocol):
    """A driver that checks its own transport and devices for ``spraystack deploy check``
    (device present, identity, firmware, limits, link quality), so the deploy job names no
    driver. Nothing is enabled and nothing moves during any of these."""

    @classmethod
    def transport_checks(cls, options: Any, context: CheckContext) -> list[CheckItem]:
        """What can be checked from the driver's options before connecting (the interface
        exists and is up, the endpoint answers); ``options``: the driver's ``Options``."""

    def commissioning_checks(self, context: CheckContext) -> list[CheckItem]:
        """Configure (the driver is UNCONFIGURED when asked), then check the devices. A
        failed configure is one ✗ row naming the device, with a fix that fits the transport;
        nothing is enabled."""

    def manifest_entries(self) -> dict:
        """What the checks read from the devices, for the deployment manifest's ``devices``
        (JSON-serialisable; e.g. identities, firmware, a PLC's answers)."""


@dataclass(frozen=True)
class LineInputs:
    """The production line's requests, as the cell PLC last reported them."""

    part_present: bool = False
    cycle_start: bool = False
    operator_reset: bool = False


@runtime_checkable
class LineHandshake(Protocol):
    """The production line's start / done handshake (``spraystack deploy serve``,
    docs/deploy.md): a device that reads part present, cycle start and operator reset, and is
    told when a cycle is done and how it went. Never blocks."""

    def line_signals_missing(self) -> list[str]:
        """The handshake's signals the device cannot carry (not mapped); empty when all are."""

    def line_inputs(self) -> LineInputs:
        """The latest line inputs (a snapshot, not a request)."""

    def line_report(self, cycle_done: bool, result_code: int | None = None) -> None:
        """Set ``result_code`` (when given), then ``cycle_done``."""


__all__ = [
    "CommissioningChecks",
    "ControlPeriodConstraint",
    "LineHandshake",
    "LineInputs",
    "PlantAxes",
    "PlantProvider",
    "SimulatedCell",
    "SimulatedValveState",
    "ValveFailSafe",
]
