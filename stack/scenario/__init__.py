"""The cell scenario: one typed object, parsed once from the cell file.

A cell file (``sim_configs/*.yaml``) is read into a frozen :class:`Scenario` — every stage's
options model *is* its section (``paint:`` is :class:`stack.deposition.options.PaintOptions`,
``planner.timing:`` :class:`stack.motion.options.TimingOptions`, ``hardware.arm:`` the named
driver's ``Options``), paths are resolved against the file's folder, and every check runs
here, with one-line errors naming the key as typed. The stages are handed their section and
never read the file again; nothing below the jobs imports this package.

    scenario = load_scenario("sim_configs/hood.yaml")
    scenario.planner.timing.control_period_s   # 0.004
    scenario.hardware.arm.driver               # "drake-sim"
"""

from __future__ import annotations

import difflib
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import PrivateAttr, ValidationError, ValidationInfo, model_validator

from stack.deposition.options import PaintOptions
from stack.errors import ConfigError
from stack.hal.faults import JOINT_FAULTS, FaultKind
from stack.hal.options import ExecutorOptions
from stack.hal.protocols import ControlPeriodConstraint
from stack.options import Options
from stack.scenario.errors import describe
from stack.scenario.hardware import (
    HardwareBase,
    expand_shorthand,
    hardware_model,
    named_drivers,
    shorthand_location,
)
from stack.scenario.sections import (
    CellInfo,
    DeployOptions,
    PlannerOptions,
    RobotOptions,
    VirtualCellOptions,
)
from stack.scenario.simulated import SimulatedBase, check_fit, section_model, simulated_roles
from stack.scenario.yaml import load_yaml
from stack.surface.options import (
    CoatingOptions,
    RasterOptions,
    SeamTuningOptions,
    SegmentationOptions,
    WorkpieceOptions,
)

__all__ = [
    "PathsScenario",
    "Scenario",
    "ScenarioSource",
    "load_paths_scenario",
    "load_scenario",
    "load_yaml",
    "parse_scenario",
    "parse_section",
]


@dataclass(frozen=True)
class ScenarioSource:
    """Where a scenario came from: the file (None: built in code) and its folder."""

    path: Path | None = None
    base: Path | None = None

    @property
    def label(self) -> str:
        return str(self.path) if self.path is not None else "<config>"


class PathsScenario(Options):
    """What `spraystack paths` reads: the part, the paint and how strokes are laid."""

    workpiece: WorkpieceOptions = WorkpieceOptions()
    paint: PaintOptions = PaintOptions()
    raster: RasterOptions = RasterOptions()
    segmentation: SegmentationOptions = SegmentationOptions()
    seam_tuning: SeamTuningOptions = SeamTuningOptions()
    coating: CoatingOptions = CoatingOptions()

    _source: ScenarioSource = PrivateAttr(default_factory=ScenarioSource)

    @property
    def source(self) -> ScenarioSource:
        return self._source


class Scenario(PathsScenario):
    """A paint cell: what `spraystack plan` / `run` / `deploy` / `virtual-cell` read."""

    cell: CellInfo = CellInfo()
    robot: RobotOptions = RobotOptions()
    planner: PlannerOptions = PlannerOptions()
    executor: ExecutorOptions = ExecutorOptions()
    hardware: HardwareBase  # the named drivers' union (hardware_model), or the sim: shorthand
    # per role, the simulated device `spraystack run` hosts on that role's transport
    simulated: SimulatedBase | None = None
    deploy: DeployOptions = DeployOptions()
    virtual_cell: VirtualCellOptions | None = None

    _shorthand: bool = PrivateAttr(default=False)

    @model_validator(mode="after")
    def _period_suits_every_device(self, info: ValidationInfo) -> Scenario:
        period = self.planner.timing.control_period_s
        shorthand = isinstance(info.context, dict) and info.context.get("shorthand")
        for role, entry in self.hardware.devices().items():
            if isinstance(entry, ControlPeriodConstraint):
                problem = entry.control_period_problem(
                    period, "sim" if shorthand else f"hardware.{role}"
                )
                if problem:
                    raise ValueError(f"planner.timing.control_period_s: {period} s {problem}")
        return self

    @model_validator(mode="after")
    def _simulated_fit_their_devices(self) -> Scenario:
        check_fit(self.simulated, self.hardware.devices(), "simulated")
        return self

    @model_validator(mode="after")
    def _virtual_faults_name_drives(self) -> Scenario:
        vc = self.virtual_cell
        if vc is None:
            return self
        joints = getattr(self.hardware.arm, "joints", None)
        for i, f in enumerate(vc.faults):
            names_joint = f.kind in JOINT_FAULTS or f.kind is FaultKind.DRIVE_FAULT
            if names_joint and joints is not None and f.joint not in joints:
                raise ValueError(f"virtual_cell.faults.{i}.joint: {f.joint!r} has no drive")
        return self

    # ------------------------------------------------------------------ derived facts
    @property
    def is_shorthand(self) -> bool:
        """True when the file gave ``sim:`` (every role on one simulated driver)."""
        return self._shorthand

    def devices(self) -> dict[str, Any]:
        """``{role: driver options entry}`` (each has ``.driver``)."""
        return self.hardware.devices()

    def drivers(self) -> list[str]:
        return self.hardware.drivers()

    def simulated_settings(self) -> dict[str, Any]:
        """``{role: settings}`` of the simulated devices ``spraystack run`` hosts."""
        return {} if self.simulated is None else self.simulated.settings()

    def device_key(self, role: str) -> str:
        """How the file names a role's device (for messages)."""
        return "sim" if self._shorthand else f"hardware.{role}"

    def digest(self) -> str:
        text = json.dumps(self.model_dump(mode="json"), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def identity(self) -> dict:
        """What cell this is, as plans and runs record it."""
        return {"name": self.cell.name, "config_sha256": self.digest()}

    def virtual_hardware(self, served: dict | None = None) -> HardwareBase:
        """``hardware:`` with the virtual cell's transports in place of the real ones (the
        I/O shares the valve's replacement when both are one PLC). ``served``: keys a
        running virtual cell reports it serves on, per role (an ephemeral port it took)."""
        if self.virtual_cell is None:
            raise ConfigError(
                f"{self.source.label}: virtual_cell: not given (the transports the virtual cell "
                "serves)"
            )
        raw = {role: entry.model_dump(mode="json") for role, entry in self.devices().items()}
        replaces = dict(self.virtual_cell.replaces)
        if "io" not in replaces and raw["io"] == raw["valve"] and "valve" in replaces:
            replaces["io"] = replaces["valve"]
        for role, keys in (served or {}).items():
            replaces[role] = {**replaces.get(role, {}), **keys}
        merged = {role: {**entry, **replaces.get(role, {})} for role, entry in raw.items()}
        model = hardware_model(named_drivers(merged))
        try:
            return model.model_validate_json(json.dumps(merged), strict=True)
        except ValidationError as exc:
            where = describe(exc, model)
            raise ConfigError(f"{self.source.label}: virtual_cell.replaces.{where}") from None


def _json_text(data: dict, source: str) -> str:
    try:
        return json.dumps(data, allow_nan=True)
    except (TypeError, ValueError) as exc:
        raise ConfigError(
            f"{source}: a value is not a plain number, text, list or map: {exc}"
        ) from None


def parse_scenario(
    data: dict | None,
    source: str | Path | None = None,
    base: Path | None = None,
    model: type[PathsScenario] = None,  # type: ignore[assignment]
) -> PathsScenario:
    """Validate a mapping as a scenario (``model``: :class:`Scenario` by default, or
    :class:`PathsScenario`); one-line ConfigError ``SOURCE: key: problem``.

    Validation is strict (no text for a number, no 1 for true; YAML lists are tuples where a
    tuple is asked for), paths are resolved against ``base``."""
    model = model or Scenario
    label = str(source) if source is not None else "<config>"
    data = dict(data or {})
    rename = None
    shorthand = False
    target: type[PathsScenario] = model
    if issubclass(model, Scenario):
        try:
            if "sim" in data:
                if "hardware" in data:
                    raise ConfigError(
                        "sim: give either hardware: (a driver per device) or sim:, not both"
                    )
                sim = data.pop("sim")
                data["hardware"] = expand_shorthand(sim)
                backend = sim.get("backend", "drake-sim") if isinstance(sim, dict) else None
                rename, shorthand = shorthand_location(backend), True
            elif "hardware" not in data:
                strays = [str(k) for k in data if k not in model.model_fields]
                for want in ("hardware", "sim"):  # before simulated: is read against it
                    typo = difflib.get_close_matches(want, strays, n=1, cutoff=0.6)
                    if typo:
                        raise ConfigError(f"unknown key {typo[0]!r} — did you mean {want!r}?")
                data["hardware"] = expand_shorthand({})
                rename, shorthand = shorthand_location("drake-sim"), True
            names = named_drivers(data["hardware"])
            simulated = simulated_roles(data.get("simulated"), data["hardware"], "simulated")
            vc = data.get("virtual_cell")
            devices = vc.get("devices") if isinstance(vc, dict) else None
            vc_devices = simulated_roles(devices, data["hardware"], "virtual_cell.devices")
        except ConfigError as exc:
            raise ConfigError(f"{label}: {exc}") from None
        target = _scenario_model(names, simulated, vc_devices)
    context = {"base": Path(base) if base is not None else None, "shorthand": shorthand}
    try:
        scenario = target.model_validate_json(_json_text(data, label), strict=True, context=context)
    except ValidationError as exc:
        raise ConfigError(f"{label}: {describe(exc, target, rename)}") from None
    except ConfigError as exc:  # a check that names its key itself
        raise ConfigError(f"{label}: {exc}") from None
    scenario._source = ScenarioSource(Path(source) if source is not None else None, base)
    if isinstance(scenario, Scenario):
        scenario._shorthand = shorthand
        if scenario.virtual_cell is not None:
            served = scenario.virtual_hardware()  # the replaced entries: still valid options
            try:
                check_fit(scenario.virtual_cell.devices, served.devices(), "virtual_cell.devices")
            except ValueError as exc:
                raise ConfigError(f"{label}: {exc}") from None
    return scenario


_MODELS: dict[tuple, type[Scenario]] = {}


def _scenario_model(
    names: tuple[str, ...], simulated: tuple = (), vc_devices: tuple = ()
) -> type[Scenario]:
    """The scenario model whose ``hardware:`` is the union of the drivers ``names`` and
    whose ``simulated:`` / ``virtual_cell.devices:`` are typed by the simulators of the
    (role, driver) pairs they name."""
    from pydantic import create_model

    key = (names, simulated, vc_devices)
    if key not in _MODELS:
        vc_model = create_model(
            "VirtualCellOptions",
            __base__=VirtualCellOptions,
            devices=(section_model(vc_devices, "VirtualCellDevices"), None),
        )
        _MODELS[key] = create_model(
            "Scenario",
            __base__=Scenario,
            hardware=(hardware_model(names), ...),
            simulated=(section_model(simulated, "SimulatedOptions") | None, None),
            virtual_cell=(vc_model | None, None),
        )
    return _MODELS[key]


def parse_section(model: type[Options], data: dict, where: str) -> Options:
    """One section checked on its own (a CLI option overriding it): ``where: key: problem``."""
    try:
        return model.model_validate_json(_json_text(data, where), strict=True)
    except ValidationError as exc:
        raise ConfigError(f"{where}: {describe(exc, model)}") from None


def load_scenario(path: str | Path) -> Scenario:
    """The cell file at ``path`` as a :class:`Scenario` (ConfigError, one line, if not)."""
    path = Path(path)
    return parse_scenario(load_yaml(path), path, path.resolve().parent, Scenario)


def load_paths_scenario(path: str | Path | None) -> PathsScenario:
    """What `spraystack paths --config` reads: a paths file, or a whole cell file (checked as
    one) of which the paths sections are taken. None: the defaults."""
    if path is None:
        return PathsScenario()
    path = Path(path)
    data = load_yaml(path)
    base = path.resolve().parent
    if set(data) - set(PathsScenario.model_fields):
        cell = parse_scenario(data, path, base, Scenario)
        out = PathsScenario(**{k: getattr(cell, k) for k in PathsScenario.model_fields})
        out._source = cell.source
        return out
    return parse_scenario(data, path, base, PathsScenario)
