"""A part catalogue: one cell template and the parts to plan in it (`spraystack batch`).

    name: demo-catalogue            # optional, shown in the batch's index.html
    template: plate.yaml            # a cell file (relative to the catalogue) or a mapping
    parts:
      - name: bracket               # the part's folder in the batch output (default: the
        mesh: parts/bracket_mm.obj  #   mesh's file name); relative to the catalogue
        units: mm                   # the workpiece keys a part usually changes ...
        pose: {xyz: [0, 0, 0.1], rpy_deg: [0, 0, 90]}
        spray_side: auto
        raster: {standoff_mm: 120}  # ... and any cell section, merged into the template's
        robot: {base_pose: {xyz: [-1.0, 0.2, -0.35]}}

Each part is the template with the part's sections merged in (mappings key by key, any
other value replaced) and ``mesh``, ``units``, ``pose``, ``spray_side`` set in its
``workpiece:``; it is validated as a cell file at load, so a part's error reads like a cell
file's, led by the catalogue and the entry: ``catalogue.yaml: parts.2 (bracket):
raster.standoff_mm: Input should be greater than 0``. Paths in the template file are
relative to the template, paths in the catalogue to the catalogue; both are made absolute
here, so a part travels to another machine as one self-contained mapping
(:attr:`CataloguePart.cell`).
"""

from __future__ import annotations

import hashlib
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import Field, create_model

from stack.errors import ConfigError
from stack.options import Options, resolve_config_path
from stack.scenario import Scenario, load_yaml, parse_scenario, parse_section

#: the part keys that go into its ``workpiece:`` section
WORKPIECE_KEYS = ("mesh", "units", "pose", "spray_side")
#: what a batch writes beside the part folders: no part may be called so
RESERVED_NAMES = frozenset({"summary.json", "summary.csv", "index.html", "thumbnails"})
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$")


class CatalogueFile(Options):
    """The catalogue's top level (a part is checked by :data:`PartEntry` and as a cell)."""

    name: str | None = None
    template: str | dict[str, Any] | None = None
    parts: list[dict[str, Any]] = Field(min_length=1)


#: a part entry: its name, the workpiece keys and any cell section (checked as a cell later)
PartEntry = create_model(
    "PartEntry",
    __base__=Options,
    name=(str | None, None),
    **{k: (Any, None) for k in WORKPIECE_KEYS},
    sim=(Any, None),
    **{k: (Any, None) for k in Scenario.model_fields},
)


@dataclass(frozen=True)
class CataloguePart:
    """One part, validated: ``cell`` is the mapping that plans it (template merged with the
    entry, every path absolute), ``scenario`` the same parsed, ``files`` the files its plan
    reads (the mesh, a stripe table), ``label`` how its errors begin."""

    index: int
    name: str
    label: str
    entry: dict
    cell: dict
    scenario: Scenario
    files: tuple[str, ...]

    def input_sha256(self, options: dict | None = None, version: str | None = None) -> str:
        """What the part's plan depends on: the merged cell (template and entry), the
        content of every file it reads, spray-stack's version and ``options`` (the batch's
        own, e.g. ``place``). Equal hashes: the earlier plan stands."""
        files = {path: file_sha256(path) for path in self.files}
        robot = self.scenario.robot.description
        if robot.endswith((".yaml", ".yml")) and os.path.isfile(robot):
            files[robot] = file_sha256(robot)
        doc = {
            "cell": self.cell,
            "files": files,
            "spray_stack": version or spray_stack_version(),
            "options": options or {},
        }
        return hashlib.sha256(_canonical(doc).encode()).hexdigest()


@dataclass(frozen=True)
class Catalogue:
    path: Path
    name: str
    template_label: str
    template: dict  # the template as written, its paths absolute
    parts: tuple[CataloguePart, ...]

    def part(self, name: str) -> CataloguePart:
        return next(p for p in self.parts if p.name == name)


def spray_stack_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("spray-stack")
    except PackageNotFoundError:
        return "unknown"


def file_sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _canonical(data: Any) -> str:
    import json

    return json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=True)


def merge(base: dict, over: dict) -> dict:
    """``over`` merged into ``base``: mappings key by key, any other value replaced."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def absolute_paths(raw: Any, parsed: Any) -> Any:
    """``raw`` (a mapping as written) with each relative path replaced by the absolute one
    validation resolved it to (``parsed``: the scenario dumped), so the mapping no longer
    depends on the folder it was read from. A value is taken as a resolved path only where
    the parsed one is absolute and names the same file."""
    if isinstance(raw, dict) and isinstance(parsed, dict):
        return {k: absolute_paths(v, parsed[k]) if k in parsed else v for k, v in raw.items()}
    if isinstance(raw, list) and isinstance(parsed, list) and len(raw) == len(parsed):
        return [absolute_paths(a, b) for a, b in zip(raw, parsed, strict=True)]
    if (
        isinstance(raw, str)
        and isinstance(parsed, str)
        and raw != parsed
        and os.path.isabs(parsed)
        and Path(parsed).name == Path(raw).name
    ):
        return parsed
    return raw


def _one_line(exc: ConfigError, label: str, lifted: set[str]) -> ConfigError:
    """A part's cell error with the workpiece keys it gave at its own level named so."""
    text = str(exc)
    rest = text[len(label) + 2 :] if text.startswith(f"{label}: ") else None
    if rest is not None:
        for key in lifted:
            if rest.startswith((f"workpiece.{key}:", f"workpiece.{key}.")):
                return ConfigError(f"{label}: {rest[len('workpiece.') :]}")
    return exc


def _planner_files(scenario: Scenario) -> tuple[str, ...]:
    files = []
    if not scenario.workpiece.mesh.startswith("demo:"):
        files.append(scenario.workpiece.mesh)
    if scenario.paint.stripe is not None:
        files.append(scenario.paint.stripe.file)
    return tuple(files)


def _template(data: CatalogueFile, path: Path) -> tuple[dict, str, Path]:
    """The template as written (its paths made absolute), its label and its folder."""
    here = path.resolve().parent
    if data.template is None:
        return {}, f"{path}: template", here
    if isinstance(data.template, str):
        file = Path(resolve_config_path(data.template, here))
        if not file.is_file():
            raise ConfigError(f"{path}: template: {file}: no such cell file")
        raw, label, base = load_yaml(file), str(file), file.parent
    else:
        raw, label, base = dict(data.template), f"{path}: template", here
    parsed = parse_scenario(raw, label, base, Scenario)
    return absolute_paths(raw, parsed.model_dump(mode="json")), label, base


def _default_name(mesh: str) -> str:
    return mesh[5:] if mesh.startswith("demo:") else Path(mesh).stem


def load_catalogue(path: str | os.PathLike) -> Catalogue:
    """The catalogue at ``path``, every part validated as a cell (one-line ConfigError that
    names the entry); mesh files must exist (a broken one fails its part, not the load)."""
    path = Path(path)
    data = parse_section(CatalogueFile, load_yaml(path), str(path))
    template, template_label, _ = _template(data, path)
    here = path.resolve().parent
    parts: list[CataloguePart] = []
    seen: dict[str, int] = {}
    for i, entry in enumerate(data.parts):
        where = f"{path}: parts.{i}"
        if not isinstance(entry, dict):
            raise ConfigError(f"{where}: a part is a mapping (name, mesh, ...)")
        parse_section(PartEntry, entry, where)  # unknown keys named, with the nearest
        mesh = entry.get("mesh")
        if mesh is None:
            mesh = (template.get("workpiece") or {}).get("mesh")
            if mesh is None:
                raise ConfigError(f"{where}: mesh: required (the template gives none)")
        if not isinstance(mesh, str):
            raise ConfigError(f"{where}: mesh: a file name or demo:NAME, got {mesh!r}")
        name = entry.get("name") or _default_name(mesh)
        if not isinstance(name, str) or not _NAME.match(name) or name in RESERVED_NAMES:
            raise ConfigError(
                f"{where}: name: {name!r} cannot name the part's folder (letters, digits, "
                f"'.', '_', '-', not {', '.join(sorted(RESERVED_NAMES))})"
            )
        if name in seen:
            raise ConfigError(
                f"{where}: name: {name!r} is also parts.{seen[name]}'s; give each part its "
                "own name:"
            )
        seen[name] = i
        label = f"{where} ({name})"
        sections = {k: v for k, v in entry.items() if k != "name" and k not in WORKPIECE_KEYS}
        lifted = {k for k in WORKPIECE_KEYS if k in entry}
        workpiece = dict(sections.get("workpiece") or {})
        for key in lifted & set(workpiece):
            raise ConfigError(f"{label}: {key}: given twice (also as workpiece.{key})")
        workpiece.update({k: entry[k] for k in lifted})
        if "mesh" in workpiece:
            workpiece["mesh"] = resolve_config_path(str(workpiece["mesh"]), here)
        if workpiece:
            sections["workpiece"] = workpiece
        if "sim" in sections and "hardware" in template:
            template_here = {k: v for k, v in template.items() if k != "hardware"}
        elif "hardware" in sections and "sim" in template:
            template_here = {k: v for k, v in template.items() if k != "sim"}
        else:
            template_here = template
        cell = merge(template_here, sections)
        try:
            scenario = parse_scenario(cell, label, here, Scenario)
        except ConfigError as exc:
            raise _one_line(exc, label, lifted) from None
        cell = absolute_paths(cell, scenario.model_dump(mode="json"))
        files = _planner_files(scenario)
        for file in files:
            if not os.path.isfile(file):
                key = "mesh" if file == scenario.workpiece.mesh else "paint.stripe.file"
                raise ConfigError(f"{label}: {key}: {file}: no such file")
        parts.append(CataloguePart(i, name, label, dict(entry), cell, scenario, files))
    name = data.name or path.stem
    return Catalogue(path, name, template_label, template, tuple(parts))
