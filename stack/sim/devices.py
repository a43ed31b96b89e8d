"""Device models of the simulated cell that are not multibody physics: the spray valve
(:class:`stack.hal.valve.ValveModel`, the one valve model) and the cell's safety inputs. Both
are advanced with the simulator's clock by :class:`stack.sim.cell.SimCell`."""

from __future__ import annotations

from dataclasses import dataclass

from stack.hal.valve import ValveModel

__all__ = ["CellIOModel", "ValveModel"]


@dataclass
class CellIOModel:
    """Safety inputs as wired: E-stop (True = pressed), booth door, paint pressure switch."""

    estop_pressed: bool = False
    door_closed: bool = True
    paint_pressure_ok: bool = True
