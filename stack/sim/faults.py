"""Faults injected into the simulated cell (pass them in ``SimOptions.faults``).

Every fault acts *inside* the simulation - on the drive model, the plant or a device model -
from simulated time ``at_s`` on, so the executor can only find out through its normal checks
(following error, device fault texts, cell inputs), exactly as on a real cell.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class JointLag:
    """The drive of ``joint`` (name or index) follows its set-point through a first-order
    lag of ``time_constant_s`` from ``at_s`` on (a sluggish / mistuned servo)."""

    joint: str | int
    time_constant_s: float = 0.5
    at_s: float = 0.0


@dataclass(frozen=True)
class JointStick:
    """``joint`` seizes at ``at_s``: Drake locks it (zero velocity whatever the torque)."""

    joint: str | int
    at_s: float = 0.0


@dataclass(frozen=True)
class ValveStuckClosed:
    """From ``at_s`` on the spray valve does not open when commanded (it still closes)."""

    at_s: float = 0.0


@dataclass(frozen=True)
class EStop:
    """The E-stop is pressed at ``at_s`` (and stays pressed)."""

    at_s: float = 0.0


@dataclass(frozen=True)
class DoorOpen:
    """The booth door is opened at ``at_s``."""

    at_s: float = 0.0


@dataclass(frozen=True)
class PaintPressureLow:
    """The paint supply pressure drops below its switch point at ``at_s``."""

    at_s: float = 0.0


Fault = JointLag | JointStick | ValveStuckClosed | EStop | DoorOpen | PaintPressureLow

__all__ = [
    "DoorOpen",
    "EStop",
    "Fault",
    "JointLag",
    "JointStick",
    "PaintPressureLow",
    "ValveStuckClosed",
]
