"""``hardware:``: one device entry per role, a union of the drivers' options discriminated by
``driver:``, assembled from the driver registry (a driver declares its ``Options`` beside its
backend, stack.hal.registry).

The union is built for the drivers a file names — validating against the registry's other
drivers could not change the result — so a cell pays only for the drivers it uses.
"""

from __future__ import annotations

import difflib
import functools
from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, Field, create_model, model_validator

from stack.errors import ConfigError
from stack.hal.interfaces import ROLES
from stack.hal.registry import driver_class, registered_drivers, whole_cell_drivers
from stack.options import Options

#: what the ``sim:`` shorthand of the drake-sim driver takes beside ``backend``
SHORTHAND_BACKEND = "drake-sim"


@functools.cache
def device_model(name: str) -> type[BaseModel]:
    """The options model of driver ``name`` with its ``driver:`` tag (a subclass of the
    driver's own ``Options``, so ``isinstance(entry, CanOpen402Options)`` holds)."""
    cls = driver_class(name, "driver")
    if cls.Options is None:
        raise ConfigError(f"driver {name!r} declares no Options")
    return create_model(
        f"{cls.Options.__name__}Entry",
        __base__=cls.Options,
        __module__=cls.Options.__module__,
        driver=(Literal[name], name),
    )


class HardwareBase(Options):
    """Checks every hardware model shares: each role's driver drives that role."""

    @model_validator(mode="after")
    def _roles(self):
        for role in ROLES:
            entry = getattr(self, role)
            provides = driver_class(entry.driver).provides
            if role not in provides:
                raise ValueError(
                    f"{role}.driver: {entry.driver!r} drives {', '.join(sorted(provides))}, "
                    f"not the {role}"
                )
        return self

    def devices(self) -> dict[str, Any]:
        """``{role: options entry}``: equal entries (one PLC serving the valve and the I/O,
        a YAML anchor) are one device."""
        return {role: getattr(self, role) for role in ROLES}

    def drivers(self) -> list[str]:
        return list(dict.fromkeys(getattr(self, role).driver for role in ROLES))


@functools.cache
def hardware_model(names: tuple[str, ...]) -> type[HardwareBase]:
    """The ``hardware:`` model for a file naming the drivers ``names``."""
    models = tuple(device_model(n) for n in names)
    entry: Any = (
        models[0]
        if len(models) == 1
        else Annotated[
            Union[models], Field(discriminator="driver")  # noqa: UP007 - a runtime union
        ]
    )
    return create_model(
        "HardwareOptions",
        __base__=HardwareBase,
        **{role: (entry, ...) for role in ROLES},
    )


def named_drivers(hardware: Any) -> tuple[str, ...]:
    """The driver names of a raw ``hardware:`` mapping; ConfigError naming the key for a
    missing or unknown one."""
    if not isinstance(hardware, dict):
        raise ConfigError(f"hardware: must be a mapping of {', '.join(ROLES)}")
    for key in hardware:
        if key not in ROLES:
            close = difflib.get_close_matches(str(key), ROLES, n=1, cutoff=0.6)
            hint = f"did you mean {close[0]!r}?" if close else f"(known: {', '.join(ROLES)})"
            raise ConfigError(f"hardware: unknown key {key!r} — {hint}")
    names = []
    for role in ROLES:
        entry = hardware.get(role)
        if entry is None:
            raise ConfigError(f"hardware.{role}: required, {{driver: NAME, <its options>}}")
        name = entry.get("driver") if isinstance(entry, dict) else None
        if not isinstance(name, str):
            typo = difflib.get_close_matches("driver", list(entry or {}), n=1, cutoff=0.6)
            if "driver" not in (entry or {}) and typo:
                raise ConfigError(
                    f"hardware.{role}: unknown key {typo[0]!r} — did you mean 'driver'?"
                )
            raise ConfigError(f"hardware.{role}.driver: required, a driver name")
        if name not in registered_drivers():
            known = ", ".join(sorted(registered_drivers()))
            raise ConfigError(f"hardware.{role}.driver: unknown driver {name!r} (known: {known})")
        driver_class(name, f"hardware.{role}.driver")  # importable and a Backend
        names.append(name)
    return tuple(sorted(set(names)))


def expand_shorthand(sim: Any) -> dict:
    """``sim:`` (every role on one whole-cell driver) as the ``hardware:`` it stands for.

    drake-sim takes its options beside ``backend``; another whole-cell driver takes them
    under ``sim.options``."""
    if not isinstance(sim, dict):
        raise ConfigError("sim: must be a mapping")
    sim = dict(sim)
    backend = sim.pop("backend", SHORTHAND_BACKEND)
    if not isinstance(backend, str) or backend not in registered_drivers():
        known = ", ".join(whole_cell_drivers())
        raise ConfigError(f"sim.backend: unknown backend {backend!r} (known: {known})")
    if backend != SHORTHAND_BACKEND:
        if set(driver_class(backend).provides) != set(ROLES):
            raise ConfigError(
                f"sim.backend: {backend!r} does not drive a whole cell; "
                "name a driver per device in hardware:"
            )
        extra = sorted(set(sim) - {"options"})
        if extra:
            raise ConfigError(
                f"sim.{extra[0]}: not an option of backend {backend!r} (give them in sim.options)"
            )
        sim = dict(sim.get("options") or {})
    entry = {"driver": backend, **sim}
    return {role: entry for role in ROLES}


def shorthand_location(backend: str):
    """Map an error location inside the expanded ``sim:`` back to what the user wrote."""

    def rename(shown: list[str]) -> list[str]:
        if len(shown) >= 2 and shown[0] == "hardware" and shown[1] in ROLES:
            rest = ["backend" if k == "driver" else k for k in shown[2:]]
            if backend != SHORTHAND_BACKEND and rest and rest[0] != "backend":
                return ["sim", "options", *rest]
            return ["sim", *rest]
        return shown

    return rename
