"""``simulated:`` and ``virtual_cell.devices:``: per role, the settings of the simulated
device standing in for that role's device, typed by the simulator plugin of the role's
driver (``simulator_for(hardware.<role>.driver).Options``, stack.hal.simulated), assembled
like ``hardware:`` for the roles a file names.

``simulated:`` is what ``spraystack run`` hosts in its own process (on the transports of
``hardware:``); ``virtual_cell.devices:`` how the virtual cell's devices behave (on the
transports of ``virtual_cell.replaces``; a role not given: its simulator's defaults).
"""

from __future__ import annotations

import difflib
import functools
from typing import Any

from pydantic import create_model

from stack.errors import ConfigError
from stack.hal.interfaces import ROLES
from stack.hal.simulated import simulator_for
from stack.options import Options


class SimulatedBase(Options):
    """The settings of each simulated role (None: the role's device is the real one)."""

    def settings(self) -> dict[str, Any]:
        """``{role: its simulator's Options}`` for the roles given."""
        return {role: getattr(self, role) for role in ROLES if getattr(self, role, None)}


def simulated_roles(section: Any, hardware: dict, key: str) -> tuple[tuple[str, str], ...]:
    """``((role, driver), ...)`` of a raw ``simulated:``-like section, against the raw
    ``hardware:`` mapping; ConfigError naming the key for a role that is not one, or whose
    driver has no simulated device."""
    if section is None:
        return ()
    if not isinstance(section, dict):
        raise ConfigError(f"{key}: must be a mapping of {', '.join(ROLES)} to settings")
    pairs = []
    for role in section:
        if role not in ROLES:
            close = difflib.get_close_matches(str(role), ROLES, n=1, cutoff=0.6)
            hint = f"did you mean {close[0]!r}?" if close else f"(known: {', '.join(ROLES)})"
            raise ConfigError(f"{key}: unknown key {role!r} — {hint}")
        entry = hardware.get(role)
        driver = entry.get("driver") if isinstance(entry, dict) else None
        simulator_for(str(driver), f"{key}.{role}")  # one line if it has none
        pairs.append((role, str(driver)))
    return tuple(pairs)


@functools.cache
def section_model(pairs: tuple[tuple[str, str], ...], name: str) -> type[SimulatedBase]:
    """The model of a section naming ``pairs`` (role, driver)."""
    fields: dict[str, Any] = {
        role: (simulator_for(driver).Options | None, None) for role, driver in pairs
    }
    return create_model(name, __base__=SimulatedBase, **fields)


def check_fit(section: SimulatedBase | None, devices: dict, key: str) -> None:
    """Each role's settings against its device entry (``Simulator.check``): ValueError
    ``key.role: problem``."""
    if section is None:
        return
    for role, settings in section.settings().items():
        entry = devices[role]
        try:
            simulator_for(entry.driver).check(entry, settings)
        except ValueError as exc:
            raise ValueError(f"{key}.{role}: {exc}") from None
