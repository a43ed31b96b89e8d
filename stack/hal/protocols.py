"""Capabilities a driver (or its options) may offer beyond the lifecycle, declared here so
nothing is reached by ``hasattr``: the stack asks ``isinstance(x, Protocol)`` and a driver
author sees what exists to implement."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from stack.hal.interfaces import SimulatedCell
from stack.hal.simulated import PlantAxes, PlantProvider


@runtime_checkable
class ControlPeriodConstraint(Protocol):
    """Driver options that constrain the control period (a simulator stepping a whole number
    of plant steps per period). Checked when the scenario is read and when a trajectory is
    loaded for a run."""

    def control_period_problem(self, period_s: float, key: str = "hardware") -> str | None:
        """Why ``period_s`` does not suit this device (a phrase after the period), or None."""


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


__all__ = [
    "ControlPeriodConstraint",
    "PlantAxes",
    "PlantProvider",
    "SimulatedCell",
    "SimulatedValveState",
    "ValveFailSafe",
]
