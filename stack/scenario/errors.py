"""The one way a config problem is told: one line, the key as the user typed it, and for a
misspelled key the nearest valid one."""

from __future__ import annotations

import difflib
import re
import types
import typing
from typing import Any

from pydantic import BaseModel, ValidationError

_KEY = re.compile(r"^([\w\-]+(?:\.[\w\-]+)*): ")
_TYPE_ERRORS = ("_type", "_parsing", "literal_error", "enum", "is_instance_of")


def _members(tp: Any) -> list[Any]:
    """The alternatives of a (possibly Optional / Annotated) type."""
    while typing.get_origin(tp) is typing.Annotated:
        tp = typing.get_args(tp)[0]
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        out = []
        for arg in typing.get_args(tp):
            out.extend(_members(arg))
        return [m for m in out if m is not type(None)]
    return [tp]


def _model_of(tp: Any) -> type[BaseModel] | None:
    models = [m for m in _members(tp) if isinstance(m, type) and issubclass(m, BaseModel)]
    return models[0] if len(models) == 1 else None


def _tag_of(model: type[BaseModel]) -> str | None:
    field = model.model_fields.get("driver")
    if field is None:
        return None
    args = typing.get_args(field.annotation)
    return args[0] if typing.get_origin(field.annotation) is typing.Literal and args else None


def _label_matches(label: str, member: Any) -> bool:
    """Whether pydantic's label of a union branch (``float``, ``tuple[float, ...]``) is
    ``member``."""
    origin = typing.get_origin(member) or member
    name = getattr(origin, "__name__", str(origin))
    return label.split("[", 1)[0] == name


def walk(root: type[BaseModel], loc: tuple) -> tuple[list[str], type[BaseModel] | None, int]:
    """The location as the user wrote it (union tags and branch labels dropped), the model
    of the value there (None where it is not a model), and how many of the shown parts lead
    to the first union (the value the branches are alternatives for)."""
    shown: list[str] = []
    tp: Any = root
    stem: int | None = None
    for part in loc:
        members = _members(tp)
        if isinstance(part, str) and len(members) > 1:
            tagged = {
                _tag_of(m): m for m in members if isinstance(m, type) and issubclass(m, BaseModel)
            }
            if part in tagged:  # a discriminated union's tag: not a key the user typed
                tp = tagged[part]
                continue
            branch = next((m for m in members if _label_matches(part, m)), None)
            if branch is not None or not any(
                isinstance(m, type) and issubclass(m, BaseModel) and part in m.model_fields
                for m in members
            ):  # one branch of a plain union: the others are alternatives for this value
                stem = len(shown) if stem is None else stem
                tp = branch
                continue
        shown.append(str(part))
        model = _model_of(tp)
        if model is not None and isinstance(part, str):
            field = model.model_fields.get(part)
            tp = field.annotation if field is not None else None
            continue
        container = next((m for m in members if typing.get_origin(m) in (list, tuple, dict)), None)
        if container is None:
            tp = None
            continue
        args = typing.get_args(container)
        if typing.get_origin(container) is dict:
            tp = args[1] if len(args) == 2 else None
        elif typing.get_origin(container) is tuple and args and args[-1] is not Ellipsis:
            tp = args[part] if isinstance(part, int) and part < len(args) else None
        else:
            tp = args[0] if args else None
    return shown, _model_of(tp) if tp is not None else None, len(shown) if stem is None else stem


def _known(model: type[BaseModel] | None) -> list[str]:
    return sorted(model.model_fields) if model is not None else []


def describe(exc: ValidationError, root: type[BaseModel], rename=None) -> str:
    """One line for a validation failure: ``where: what``, ``(and N more)``.

    An unknown key comes first (a misspelled key also makes the key it stands for missing):
    ``hardware.arm.joints.joint_1: unknown key 'gear_ration' — did you mean 'gear_ratio'?``.
    Of the branches a value failed (``float`` or a list of them) the one that got furthest
    is told. ``rename(shown)`` may map a location to the one the user wrote (the ``sim:``
    shorthand).
    """
    errors = exc.errors(include_url=False)
    groups: dict[tuple, list[dict]] = {}
    for e in errors:
        shown, _, stem = walk(root, tuple(e["loc"]))
        key = shown[:stem] if rename is None else rename(shown[:stem])
        groups.setdefault(tuple(key), []).append(e)  # one entry the shorthand copied: once
    ordered = sorted(
        groups.values(), key=lambda g: not any(e["type"] == "extra_forbidden" for e in g)
    )
    first = max(ordered[0], key=lambda e: (e["type"] == "extra_forbidden", len(e["loc"])))
    shown, _, _ = walk(root, tuple(first["loc"]))
    if rename is not None:
        shown = rename(shown)
    dropped = 0
    literal_key = first["type"] == "literal_error" and first["loc"][-1:] == ("[key]",)
    if first["type"] == "extra_forbidden" or literal_key:
        # an unknown key of a model, or of a mapping whose keys are a fixed few
        loc = tuple(first["loc"][:-2] if literal_key else first["loc"][:-1])
        key = str(first["input"]) if literal_key else (shown[-1] if shown else "?")
        parent, holder, _ = walk(root, loc)
        if literal_key:
            known = re.findall(r"'([^']*)'", first.get("ctx", {}).get("expected", ""))
        else:
            known = _known(holder)
        if rename is not None:  # the keys as the user's shorthand spells them
            known = sorted(rename([*parent, k])[-1] for k in known)
            parent = rename(parent)
        close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
        if close:
            text = f"unknown key {key!r} — did you mean {close[0]!r}?"
            missing = tuple(first["loc"][:-1]) + (close[0],)
            dropped = sum(
                1 for e in errors if e["type"] == "missing" and tuple(e["loc"]) == missing
            )
        elif known:
            text = f"unknown key {key!r} (known: {', '.join(known)})"
        else:
            text = f"unknown key {key!r}"
        shown = parent
    else:
        text = first["msg"]
        if first["type"] == "value_error" and text.startswith("Value error, "):
            text = text[len("Value error, ") :]
        elif first["type"] == "missing":
            text = "required"
        elif any(t in first["type"] for t in _TYPE_ERRORS):
            text = f"{text}, got {first['input']!r}"
    where = ".".join(shown)
    head = _KEY.match(text) if first["type"] == "value_error" else None
    if head:  # a check that names the key inside its section: join the two
        where = f"{where}.{head.group(1)}" if where else head.group(1)
        text = text[head.end() :]
    more = len(groups) - 1 - dropped
    line = f"{where}: {text}" if where else text
    return line + (f" (and {more} more)" if more > 0 else "")
