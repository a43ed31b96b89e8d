"""Hardware abstraction layer: interfaces, driver registry and the streaming executor."""

from stack.hal.interfaces import (
    OK,
    ArmInterface,
    ArmState,
    Backend,
    CellBackend,
    CellInputs,
    CellIOInterface,
    DriverContext,
    JointLimits,
    Lifecycle,
    Result,
    SimulatedCell,
    ValveInterface,
    ValveState,
)
from stack.hal.registry import build_cell, create_backend, driver_class, registered_drivers

__all__ = [
    "OK",
    "ArmInterface",
    "ArmState",
    "Backend",
    "CellBackend",
    "CellIOInterface",
    "CellInputs",
    "DriverContext",
    "JointLimits",
    "Lifecycle",
    "Result",
    "SimulatedCell",
    "ValveInterface",
    "ValveState",
    "build_cell",
    "create_backend",
    "driver_class",
    "registered_drivers",
]
