"""Drivers by name, as python-can picks an interface: built-ins merged with the
``spraystack.drivers`` entry-point group, so a driver in ``drivers/`` or in another package
plugs in by declaring one entry point, without editing this module::

    [project.entry-points."spraystack.drivers"]
    my-drive = "my_package.backend:MyDriveBackend"   # a stack.hal.interfaces.Backend subclass

A driver class is imported only when a cell names it, so a cell without Drake or without
fieldbus libraries pays only for what it runs.
"""

from __future__ import annotations

import functools
import importlib
from importlib.metadata import entry_points

from stack.errors import ConfigError
from stack.hal.interfaces import ROLES, Backend, CellBackend, DriverContext

GROUP = "spraystack.drivers"

#: built-in drivers (``module:class``); entry points with the same name take precedence.
#: Every other driver, ``fake`` included, comes in through the entry-point group.
BUILTIN_DRIVERS: dict[str, str] = {
    "drake-sim": "stack.sim.backend:DrakeSimBackend",
}


@functools.cache
def registered_drivers() -> dict[str, str]:
    """Every known driver name -> ``module:class``."""
    found = dict(BUILTIN_DRIVERS)
    for ep in entry_points(group=GROUP):
        found[ep.name] = ep.value
    return found


def whole_cell_drivers() -> list[str]:
    """Drivers that serve every role (what the ``sim:`` shorthand can name)."""
    out = []
    for name in sorted(registered_drivers()):
        try:
            cls = driver_class(name)
        except ConfigError:
            continue
        if set(cls.provides) >= set(ROLES):
            out.append(name)
    return out


def driver_class(name: str, where: str = "driver", noun: str = "driver") -> type[Backend]:
    """The Backend subclass registered as ``name`` (one-line ConfigError if unknown/broken)."""
    drivers = registered_drivers()
    if name not in drivers:
        known = whole_cell_drivers() if noun == "backend" else sorted(drivers)
        raise ConfigError(f"{where}: unknown {noun} {name!r} (known: {', '.join(known)})")
    module_name, _, attr = drivers[name].partition(":")
    try:
        cls = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(
            f"{where}: driver {name!r} ({drivers[name]}) cannot be loaded: {exc}"
        ) from None
    if not (isinstance(cls, type) and issubclass(cls, Backend)):
        raise ConfigError(f"{where}: driver {name!r} ({drivers[name]}) is not a HAL Backend")
    return cls


def build_cell(devices: dict, context: DriverContext, name: str | None = None) -> CellBackend:
    """A cell from ``{role: driver options entry}`` (the scenario's ``hardware:``; each entry
    carries ``.driver``): one driver instance per distinct (driver, options), composed into a
    :class:`CellBackend` (not configured yet)."""
    instances: list[tuple[object, Backend]] = []
    roles: dict[str, Backend] = {}
    for role in ROLES:
        entry = devices[role]
        driver = next((d for key, d in instances if key == entry), None)
        if driver is None:
            cls = driver_class(entry.driver, f"hardware.{role}.driver")
            if role not in cls.provides:
                raise ConfigError(
                    f"hardware.{role}.driver: {entry.driver!r} provides "
                    f"{', '.join(sorted(cls.provides))}, not the {role}"
                )
            driver = cls.create(entry, context)
            instances.append((entry, driver))
        roles[role] = driver
    return CellBackend(roles, name=name)


def create_backend(name: str, **kwargs) -> Backend:
    """Build the ``drake-sim`` (or another factory-style) backend by name: the module's
    ``create_backend(**kwargs)``, configured and activated."""
    cls = driver_class(name, "backend")
    module = importlib.import_module(cls.__module__)
    factory = getattr(module, "create_backend", None)
    if factory is None:
        raise ConfigError(f"backend {name!r} has no create_backend(); name it in hardware:")
    return factory(**kwargs)
