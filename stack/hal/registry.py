"""Backends by name, as python-can picks an interface: ``create_backend("drake-sim", ...)``.

Entries are ``module:factory`` strings imported on use, so a cell without Drake or without
fieldbus libraries only pays for what it runs.
"""

from __future__ import annotations

import importlib

from stack.errors import ConfigError
from stack.hal.interfaces import Backend

BACKENDS: dict[str, str] = {
    "drake-sim": "stack.sim.backend:create_backend",
}


def create_backend(name: str, **kwargs) -> Backend:
    """Build the backend registered as ``name`` with the factory's keyword arguments."""
    try:
        target = BACKENDS[name]
    except KeyError:
        choices = ", ".join(sorted(BACKENDS))
        raise ConfigError(f"unknown backend {name!r} (choose from {choices})") from None
    module_name, factory = target.split(":")
    module = importlib.import_module(module_name)
    return getattr(module, factory)(**kwargs)
