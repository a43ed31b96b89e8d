"""Job configuration (YAML), validated with pydantic; errors are one line naming the key.

Units at this edge are the trade's (mm, µm, degrees) and say so in the key names; the
``to_*`` helpers convert to the SI objects the stages take.
"""

from __future__ import annotations

import dataclasses
import functools
import re
import typing
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    TypeAdapter,
    ValidationError,
    field_validator,
    model_validator,
)

from stack.errors import ConfigError
from stack.io import read_text


class _Section(BaseModel):
    # allow_inf_nan=False: `.inf` must not pass `gt=0` and silently disable a check
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Pose(_Section):
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)


class WorkpieceConfig(_Section):
    mesh: str = "demo:hood"
    units: Literal["mm", "m", "cm", "in"] | None = None
    pose: Pose = Pose()
    # directions from the part to the gun (one or a list); auto: the views that see the
    # part's large faces (a sheet's two faces; a solid's but those on the fixture)
    spray_side: list[tuple[float, float, float]] | Literal["auto"] = "auto"
    # where the part is held, for spray_side auto: a direction from the part to the fixture
    # (its faces looking that way are not painted); auto: -z for a solid, none for a sheet
    fixture_side: tuple[float, float, float] | Literal["auto", "none"] = "auto"
    max_spray_angle_deg: float = Field(80.0, gt=0, le=90)
    # auto: refine a mesh too coarse for the spray radius and say so; true: the same, asked
    # for; false: refuse it (the opt-out)
    subdivide: bool | Literal["auto"] = "auto"
    # drop (and report) faces facing the gun that no spray side can see: covered by another
    # body or an overhang; auto: only for files with several bodies
    occlusion: bool | Literal["auto"] = True

    @field_validator("spray_side", mode="before")
    @classmethod
    def _one_or_many(cls, value: Any) -> Any:
        if isinstance(value, list | tuple) and value and not isinstance(value[0], list | tuple):
            return [value]
        return value


class StripeConfig(_Section):
    file: str
    speed_mm_s: float = Field(gt=0)
    standoff_mm: float = Field(100.0, gt=0)


class PaintConfig(_Section):
    model: Literal["parabolic", "beta", "gaussian", "elliptical"] = "parabolic"
    radius_mm: float = Field(60.0, gt=0)
    target_um: float = Field(50.0, gt=0)
    tolerance_um: float = Field(10.0, gt=0)
    params: dict[str, float] = {}
    stripe: StripeConfig | None = None


class RasterConfig(_Section):
    standoff_mm: float = Field(100.0, gt=0)
    step_mm: float = Field(10.0, ge=0.1)  # pose spacing along a stroke
    lead_mm: float = Field(80.0, ge=0)
    edge_overspray_mm: float | None = Field(None, ge=0)
    direction: tuple[float, float, float] | None = None
    # holes narrower than this are crossed with the valve open (null: the spray spot width)
    hole_bridge_mm: float | None = Field(None, ge=0)


class SegmentationConfig(_Section):
    max_normal_deviation_deg: float = Field(45.0, gt=0, le=180)
    sharp_edge_deg: float = Field(30.0, gt=0, le=180)
    min_patch_area_m2: float = Field(0.005, ge=0)
    # strips narrower than this merge into a neighbour: a width in mm, "spray" (the spray
    # spot's width) or null (off)
    min_patch_width_mm: float | Literal["spray"] | None = "spray"
    target_count: int | None = Field(None, ge=1)
    labels: list[int] | None = None


class SeamTuningConfig(_Section):
    enabled: bool = True
    iterations: int = Field(4, ge=1, le=20)
    scope: Literal["seams", "all"] = "seams"


class CoatingConfig(_Section):
    samples: int = Field(200, ge=10, le=100000)
    # points spread uniformly by area that judge the film over the whole painted surface
    area_samples: int = Field(5000, ge=100, le=1000000)
    seed: int = 0
    occlusion: bool = True
    # volume solids of the paint: wet paint volume = film volume / volume_solids
    volume_solids: float = Field(1.0, gt=0, le=1)


class PathsConfig(_Section):
    """Everything `spraystack paths` needs; the cell config of `plan`/`run` extends it."""

    workpiece: WorkpieceConfig = WorkpieceConfig()
    paint: PaintConfig = PaintConfig()
    raster: RasterConfig = RasterConfig()
    segmentation: SegmentationConfig = SegmentationConfig()
    seam_tuning: SeamTuningConfig = SeamTuningConfig()
    coating: CoatingConfig = CoatingConfig()


def _format(error: ValidationError, source: str) -> str:
    first = error.errors()[0]
    where = ".".join(str(p) for p in first["loc"]) or "(top level)"
    more = f" (and {error.error_count() - 1} more)" if error.error_count() > 1 else ""
    return f"{source}: {where}: {first['msg']}{more}"


def parse_config(data: dict | None, model: type[BaseModel], source: str = "<config>"):
    """Validate a dict against ``model``; ConfigError with the first problem, one line."""
    try:
        return model.model_validate(data or {})
    except ValidationError as exc:
        raise ConfigError(_format(exc, source)) from None
    except ConfigError as exc:  # cross-field checks name their key themselves
        raise ConfigError(f"{source}: {exc}") from None


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that refuses a key given twice in one mapping (the later would win)."""

    def construct_mapping(self, node, deep=False):
        seen: dict = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue  # `<<: *anchor` keys may be overridden, that is what they are for
            key = self.construct_object(key_node, deep=True)
            if not isinstance(key, typing.Hashable):
                continue  # SafeLoader reports unhashable keys itself
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None,
                    None,
                    f"duplicate key {key!r} (first at line {seen[key] + 1})",
                    key_node.start_mark,
                )
            seen[key] = key_node.start_mark.line
        return super().construct_mapping(node, deep)


# YAML 1.1 (PyYAML) reads `4e-3` as a string; take it as the number a user means (YAML 1.2).
_UniqueKeyLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def load_yaml(path: str | Path) -> dict:
    """Read a YAML mapping; one-line ConfigError for missing files, bad YAML, duplicate keys."""
    path = Path(path)
    text = read_text(path, "config file")
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise ConfigError(f"{path}{where}: {problem}") from None
    if data is None:
        raise ConfigError(
            f"{path}: the config file is empty; give at least the sections to change "
            "(leave the file out to use the defaults)"
        )
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: config must be a YAML mapping, got {type(data).__name__}")
    return data


def resolve_path(value: str, base: Path | None) -> str:
    """Paths in a config are relative to the config file; ``demo:`` names pass through."""
    if value.startswith("demo:") or base is None or Path(value).is_absolute():
        return value
    return str((base / value).resolve())


class CellInfo(_Section):
    name: str = "cell"


class PlaceConfig(_Section):
    """What `spraystack place` may try: mounts and bounds of the base pose (cell frame; None:
    the part's box grown by the arm's reach), and how hard it looks."""

    mounts: list[Literal["floor", "wall", "ceiling"]] = Field(["floor"], min_length=1)
    x_m: tuple[float, float] | None = None
    y_m: tuple[float, float] | None = None
    z_m: tuple[float, float] | None = None
    yaw_deg: tuple[float, float] = (-180.0, 180.0)
    part_clearance_m: float = Field(0.2, ge=0)  # the base stays this far outside the part's box
    min_reach_fraction: float = Field(0.99, gt=0, le=1)
    joint_margin_deg: float = Field(5.0, ge=0, le=45)  # screen: stay this far inside limits
    candidates: int = Field(400, ge=4, le=5000)  # coarse-screen base poses
    refine: int = Field(6, ge=0, le=100)  # local tries around each of the best four ...
    refine_rounds: int = Field(3, ge=0, le=20)  # ... per round, closer each round
    sample_poses: int = Field(48, ge=4, le=2000)  # target poses per candidate (medium stage)
    dense_poses: int = Field(400, ge=10, le=20000)  # per finalist before the full check
    full_checks: int = Field(3, ge=1, le=20)  # best candidates checked on every pose
    seed: int = 0

    @model_validator(mode="after")
    def _ordered(self) -> PlaceConfig:
        for key in ("x_m", "y_m", "z_m", "yaw_deg"):
            v = getattr(self, key)
            if v is not None and not v[0] < v[1]:
                raise ConfigError(f"robot.place.{key}: lower bound must be < upper, got {v}")
        return self


class RobotConfig(_Section):
    """``description``: a built-in robot name (``paint6``, ``orbit6``) or a robot.yaml path."""

    description: str = "paint6"
    base_pose: Pose = Pose(xyz=(-1.2, 0.0, -0.35))
    place: PlaceConfig = PlaceConfig()


class TTOIConfig(_Section):
    method: Literal["ils", "aco", "paper-aco", "exact", "greedy", "ga", "index", "lkh"] = "ils"
    # robot_time: also order by estimated robot move time (IK at the stroke ends, joint
    # trapezoids) and keep whichever order times shorter; distance: TCP air-move length only
    cost: Literal["distance", "robot_time"] = "robot_time"
    granularity: Literal["stroke", "patch"] = "stroke"
    seed: int = 0
    # the search budget: same seed + iterations = same tour on any machine (None: solver
    # default); time_limit_s is only a safety cap (None: 10 s + 10 ms per segment, <= 120 s)
    iterations: int | None = Field(None, ge=1)
    time_limit_s: float | None = Field(None, gt=0)
    retract_mm: float = Field(50.0, ge=0)
    avoid_part: bool = True
    start_at_home: bool = True


class PlannerConfig(_Section):
    ttoi: TTOIConfig = TTOIConfig()
    air_step_mm: float = Field(10.0, ge=0.1)
    # the timed trajectory must keep this clearance to the part/obstacles between poses too
    swept_clearance_mm: float = Field(5.0, ge=0)
    ik: dict[str, Any] = {}  # stack.motion.kinematics.IKOptions fields
    timing: dict[str, Any] = {}  # stack.motion.timing.TimingOptions fields

    @model_validator(mode="after")
    def _check_options(self) -> PlannerConfig:
        if self.ik:
            from stack.motion.kinematics import IKOptions

            options_from(IKOptions, self.ik, "planner.ik")
        if self.timing:
            from stack.motion.timing import TimingOptions

            if self.timing.get("allow_failed_poses"):
                raise ConfigError(
                    "planner.timing.allow_failed_poses: a plan paints every pose or refuses, "
                    "it never skips part of the part; remove the key and move the robot "
                    "(robot.base_pose, or `spraystack place`)"
                )
            options_from(TimingOptions, self.timing, "planner.timing")
        return self


class ExecutorConfig(_Section):
    # Upper bounds: beyond them the check is as good as off. A 30 deg following-error window
    # lets the arm swing well off its path (drives use a few degrees); a start 5 deg off is a
    # set-point jump, not a start tolerance; 50 missed periods (0.2 s at 4 ms) is blind
    # streaming, not a watchdog.
    following_error_deg: float = Field(3.0, gt=0, le=30)
    start_tolerance_deg: float = Field(0.5, gt=0, le=5)
    approach: bool = False
    approach_speed_fraction: float = Field(0.1, gt=0, le=1)
    stop_mode: Literal["ramp", "hold"] = "ramp"
    disable_on_stop: bool = True
    watchdog_periods: float = Field(2.0, ge=1, le=50)
    # the valve must report the commanded state within the gun's own delay plus this margin
    valve_confirm_margin_s: float = Field(0.15, gt=0, le=2)


class SimConfig(_Section):
    """The shorthand for an all-simulated cell: every role on ``backend`` (``drake-sim``),
    with that driver's options (for drake-sim: the keys below and ``options`` =
    stack.sim.SimOptions fields)."""

    backend: str = "drake-sim"
    time_step_s: float = Field(0.001, gt=0, le=0.01)
    start: Literal["trajectory", "home"] = "trajectory"
    start_q_deg: list[float] | None = None  # explicit start pose (overrides ``start``)
    meshcat: bool = True
    options: dict[str, Any] = {}  # backend-specific (stack.sim.SimOptions fields)
    faults: list[dict[str, Any]] = []

    @model_validator(mode="after")
    def _check_backend(self) -> SimConfig:
        """Refuse what the backend would refuse, before a plan is spent on it."""
        self.device()
        return self

    def device(self) -> DeviceConfig:
        """The one driver serving every role."""
        if self.backend == "drake-sim":
            from stack.sim.options import DrakeSimOptions

            fields = self.model_dump(exclude={"backend"})
            return DeviceConfig("drake-sim", _typed_options(DrakeSimOptions, fields, "sim"))
        from stack.hal.registry import driver_class

        cls = driver_class(self.backend, "sim.backend", noun="backend")
        if set(cls.provides) != {"arm", "valve", "io"}:
            raise ConfigError(
                f"sim.backend: {self.backend!r} does not drive a whole cell; "
                "name a driver per device in hardware:"
            )
        return DeviceConfig(self.backend, _typed_options(cls.Options, self.options, "sim.options"))


@dataclasses.dataclass(frozen=True)
class DeviceConfig:
    """One device of ``hardware:``: the driver's name and its typed options."""

    driver: str
    options: Any  # the driver's pydantic Options model

    def to_json(self) -> dict:
        return {"driver": self.driver, **self.options.model_dump(mode="json")}


def _typed_options(model, values: dict, where: str):
    try:
        return model.model_validate(values)
    except ValidationError as exc:
        raise ConfigError(_format(exc, where).replace(": ", ".", 1)) from None


class HardwareConfig(_Section):
    """``hardware:``: the driver of each device, ``{driver: NAME, <its options>}``.

    A device with the same driver and options as another is the same instance (one PLC
    serving the valve and the cell I/O: write it once with a YAML anchor, ``io: *plc``)."""

    arm: dict[str, Any]
    valve: dict[str, Any]
    io: dict[str, Any]

    @model_validator(mode="after")
    def _typed(self) -> HardwareConfig:
        self.devices()
        return self

    def devices(self) -> dict[str, DeviceConfig]:
        from stack.hal.registry import driver_class

        out = {}
        for role in ("arm", "valve", "io"):
            entry = dict(getattr(self, role))
            name = entry.pop("driver", None)
            if not isinstance(name, str):
                raise ConfigError(f"hardware.{role}.driver: required, a driver name")
            cls = driver_class(name, f"hardware.{role}.driver")
            if role not in cls.provides:
                raise ConfigError(
                    f"hardware.{role}.driver: {name!r} drives {', '.join(sorted(cls.provides))}, "
                    f"not the {role}"
                )
            if cls.Options is None:
                raise ConfigError(f"hardware.{role}.driver: {name!r} declares no Options")
            out[role] = DeviceConfig(name, _typed_options(cls.Options, entry, f"hardware.{role}"))
        return out


class CellConfig(PathsConfig):
    """A paint cell: `spraystack plan` / `run` read this (see sim_configs/)."""

    cell: CellInfo = CellInfo()
    robot: RobotConfig = RobotConfig()
    # factories: their validators import the stages, so not at import time of this module
    planner: PlannerConfig = Field(default_factory=PlannerConfig)
    executor: ExecutorConfig = ExecutorConfig()
    sim: SimConfig = Field(default_factory=SimConfig)
    hardware: HardwareConfig | None = None
    # `spraystack deploy` settings (stack.jobs.deploy.DeployOptions) and what the virtual cell
    # replaces of hardware: (drivers.virtual_cell.options.VirtualCellOptions); typed below
    deploy: dict[str, Any] = {}
    virtual_cell: dict[str, Any] | None = None

    @model_validator(mode="after")
    def _typed_deploy_sections(self) -> CellConfig:
        from drivers.virtual_cell.options import virtual_cell_options
        from stack.jobs.deploy import deploy_options

        deploy_options(self)
        if self.virtual_cell is not None:
            virtual_cell_options(self)
        return self

    def devices(self) -> dict[str, DeviceConfig]:
        """The driver of each device: ``hardware:``, or the ``sim:`` shorthand."""
        if self.hardware is not None:
            return self.hardware.devices()
        device = self.sim.device()
        return {"arm": device, "valve": device, "io": device}

    def drivers(self) -> list[str]:
        return list(dict.fromkeys(d.driver for d in self.devices().values()))

    @model_validator(mode="after")
    def _period_fits_sim_step(self) -> CellConfig:
        if self.hardware is not None and "sim" in self.model_fields_set:
            raise ConfigError("sim: give either hardware: (a driver per device) or sim:, not both")
        from stack.motion.timing import TimingOptions

        for role, device in self.devices().items():  # a driver that constrains the period
            check = getattr(device.options, "control_period_problem", None)
            if check is None:
                continue
            timing = options_from(TimingOptions, self.planner.timing, "planner.timing")
            period = timing.control_period_s
            problem = check(period, "sim" if self.hardware is None else f"hardware.{role}")
            if problem:
                raise ConfigError(f"planner.timing.control_period_s: {period} s {problem}")
        return self


_STRICT = ConfigDict(strict=True, allow_inf_nan=False)


@functools.cache
def _adapter(tp) -> TypeAdapter:
    return TypeAdapter(tp, config=_STRICT)


def _tuples(value: Any) -> Any:
    """YAML lists as tuples (the options dataclasses take tuples; strict mode wants them)."""
    return tuple(_tuples(v) for v in value) if isinstance(value, list | tuple) else value


def _problem(exc: ValidationError) -> str:
    """The first error of the union branch that got furthest: ``.index: message, got x``."""
    err = max(exc.errors(), key=lambda e: sum(isinstance(p, int) for p in e["loc"]))
    index = "".join(f".{p}" for p in err["loc"] if isinstance(p, int))
    return f"{index}: {err['msg']}, got {err['input']!r}"


def options_from(cls, values: dict[str, Any], where: str):
    """Build an options dataclass from a config mapping, each value checked against its field's
    type (strict: no strings for numbers, finite floats only); one-line ConfigError naming
    ``where.<field>``."""
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown keys {unknown} (known: {sorted(fields)})")
    for name, f in fields.items():
        missing = f.default is f.default_factory is dataclasses.MISSING
        if name not in values and missing:
            raise ConfigError(f"{where}.{name}: required")
    hints = typing.get_type_hints(cls)
    checked = {}
    for name, value in values.items():
        try:
            checked[name] = _adapter(hints[name]).validate_python(_tuples(value))
        except ValidationError as exc:
            raise ConfigError(f"{where}.{name}{_problem(exc)}") from None
    try:
        return cls(**checked)
    except (ConfigError, TypeError, ValueError) as exc:  # the dataclass's own checks
        text, own = str(exc), f"{cls.__name__}."
        text = f".{text[len(own) :]}" if text.startswith(own) else f": {text}"
        raise ConfigError(f"{where}{text}") from None


def sim_faults(specs: list[dict]) -> tuple:
    """Fault dataclasses (stack.sim.faults) from config entries like ``{type: EStop, at_s: 12}``."""
    from stack.sim import faults as F

    kinds = {name: getattr(F, name) for name in F.__all__ if name != "Fault"}
    out = []
    for i, spec in enumerate(specs):
        spec = dict(spec)
        kind = spec.pop("type", None)
        if not isinstance(kind, str) or kind not in kinds:
            raise ConfigError(f"sim.faults.{i}.type: must be one of {sorted(kinds)}, got {kind!r}")
        out.append(options_from(kinds[kind], spec, f"sim.faults.{i}"))
    return tuple(out)
