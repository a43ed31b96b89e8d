"""The base of every options model: a stage's options *are* its section of the cell scenario.

A stage declares its options as an :class:`Options` subclass beside its code (``stack/*/
options.py``, a driver's ``Options``); :mod:`stack.scenario` composes them into the typed
scenario and validates a YAML file against it once, at load. Keys keep the trade's units
where the user writes them (``standoff_mm``, ``following_error_deg``); the stage reads the SI
value through a property (``standoff_m``).

Paths given in a config file are relative to that file: fields typed :data:`ConfigPath` are
resolved at load from the validation context (``{"base": <config folder>}``); built in code
without a context they stay as given.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, ValidationInfo
from pydantic.functional_validators import AfterValidator

MM = 1e-3


class Options(BaseModel):
    """Frozen, strict about unknown keys; ``.inf`` / ``.nan`` refused (they must not pass a
    ``gt=0`` bound and silently switch a check off)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def resolve_config_path(value: str, base: Path | None) -> str:
    """A path as written in a config file, made absolute against the file's folder;
    ``demo:`` names (built-in parts) pass through."""
    if value.startswith("demo:") or base is None or Path(value).is_absolute():
        return value
    return str((Path(base) / value).resolve())


def _resolve(value: str, info: ValidationInfo) -> str:
    base = (info.context or {}).get("base") if isinstance(info.context, dict) else None
    return resolve_config_path(value, base)


#: a file named in a config: resolved against the config file's folder at load
ConfigPath = Annotated[str, AfterValidator(_resolve)]


def mm(value: float | None) -> float | None:
    """Millimetres (a config key) to metres, None kept."""
    return None if value is None else value * MM


def dump(options: Any) -> dict:
    """An options model as the JSON a report stores (the keys as the config spells them)."""
    return options.model_dump(mode="json")
