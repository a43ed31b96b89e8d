"""Drake-simulated paint cell behind the HAL (backend name ``drake-sim``).

``create_backend(robot_yaml, ...)`` builds a :class:`DrakeSimBackend`: a discrete
``MultibodyPlant`` with the robot and the workpiece, inverse-dynamics position control,
a spray valve with its delays, cell safety inputs, paint film accumulated from the simulated
gun, fault injection (:mod:`stack.sim.faults`) and an optional Meshcat HTML replay.
"""

from stack.sim.backend import DrakeSimBackend, create_backend
from stack.sim.faults import (
    DoorOpen,
    EStop,
    JointLag,
    JointStick,
    PaintPressureLow,
    ValveStuckClosed,
)
from stack.sim.options import SimOptions

__all__ = [
    "DoorOpen",
    "DrakeSimBackend",
    "EStop",
    "JointLag",
    "JointStick",
    "PaintPressureLow",
    "SimOptions",
    "ValveStuckClosed",
    "create_backend",
]
