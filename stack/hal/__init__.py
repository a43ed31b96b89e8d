"""Hardware abstraction layer: interfaces, backend registry and the streaming executor."""

from stack.hal.interfaces import (
    OK,
    ArmInterface,
    ArmState,
    Backend,
    CellInputs,
    CellIOInterface,
    JointLimits,
    Lifecycle,
    Result,
    ValveInterface,
    ValveState,
)
from stack.hal.registry import BACKENDS, create_backend

__all__ = [
    "BACKENDS",
    "OK",
    "ArmInterface",
    "ArmState",
    "Backend",
    "CellIOInterface",
    "CellInputs",
    "JointLimits",
    "Lifecycle",
    "Result",
    "ValveInterface",
    "ValveState",
    "create_backend",
]
