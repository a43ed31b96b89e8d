"""Drake-simulated paint cell behind the HAL (driver name ``drake-sim``).

``create_backend(robot_yaml, ...)`` builds a :class:`DrakeSimBackend`: a discrete
``MultibodyPlant`` with the robot and the workpiece, inverse-dynamics position control,
a spray valve with its delays, cell safety inputs, paint film accumulated from the simulated
gun, staged faults (:mod:`stack.hal.faults`) and an optional Meshcat HTML replay.

The package imports Drake only when the backend is asked for, so reading a scenario that
names ``drake-sim`` (its options, :mod:`stack.sim.options`) stays light.
"""

from __future__ import annotations

import importlib

__all__ = ["DrakeSimBackend", "DrakeSimOptions", "SimOptions", "create_backend"]

_HOME = {
    "DrakeSimBackend": "stack.sim.backend",
    "create_backend": "stack.sim.backend",
    "DrakeSimOptions": "stack.sim.options",
    "SimOptions": "stack.sim.options",
}


def __getattr__(name: str):
    if name in _HOME:
        return getattr(importlib.import_module(_HOME[name]), name)
    raise AttributeError(f"module 'stack.sim' has no attribute {name!r}")
