"""Job configuration (YAML), validated with pydantic; errors are one line naming the key.

Units at this edge are the trade's (mm, µm, degrees) and say so in the key names; the
``to_*`` helpers convert to the SI objects the stages take.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from stack.errors import ConfigError
from stack.io import read_text


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Pose(_Section):
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)


class WorkpieceConfig(_Section):
    mesh: str = "demo:hood"
    units: Literal["mm", "m", "cm", "in"] | None = None
    pose: Pose = Pose()
    spray_side: list[tuple[float, float, float]] = [(0.0, 0.0, 1.0)]
    max_spray_angle_deg: float = Field(80.0, gt=0, le=90)
    subdivide: bool = False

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
    step_mm: float = Field(10.0, gt=0)
    lead_mm: float = Field(80.0, ge=0)
    edge_overspray_mm: float | None = Field(None, ge=0)
    direction: tuple[float, float, float] | None = None


class SegmentationConfig(_Section):
    max_normal_deviation_deg: float = Field(45.0, gt=0, le=180)
    sharp_edge_deg: float = Field(30.0, gt=0, le=180)
    min_patch_area_m2: float = Field(0.005, ge=0)
    target_count: int | None = Field(None, ge=1)
    labels: list[int] | None = None


class SeamTuningConfig(_Section):
    enabled: bool = True
    iterations: int = Field(4, ge=1, le=20)
    scope: Literal["seams", "all"] = "seams"


class CoatingConfig(_Section):
    samples: int = Field(200, ge=10, le=100000)
    seed: int = 0
    occlusion: bool = True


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


def load_yaml(path: str | Path) -> dict:
    """Read a YAML mapping; one-line ConfigError for missing files and bad YAML."""
    path = Path(path)
    text = read_text(path, "config file")
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise ConfigError(f"{path}{where}: {problem}") from None
    if data is None:
        return {}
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


class RobotConfig(_Section):
    """``description``: a built-in robot name (``paint6``, ``orbit6``) or a robot.yaml path."""

    description: str = "paint6"
    base_pose: Pose = Pose(xyz=(-1.2, 0.0, -0.35))


class TTOIConfig(_Section):
    method: Literal["aco", "paper-aco", "exact", "greedy", "ga", "index", "lkh"] = "aco"
    granularity: Literal["stroke", "patch"] = "stroke"
    seed: int = 0
    time_limit_s: float | None = Field(2.0, gt=0)
    retract_mm: float = Field(50.0, ge=0)
    avoid_part: bool = True
    start_at_home: bool = True


class PlannerConfig(_Section):
    ttoi: TTOIConfig = TTOIConfig()
    air_step_mm: float = Field(10.0, gt=0)
    # the timed trajectory must keep this clearance to the part/obstacles between poses too
    swept_clearance_mm: float = Field(5.0, ge=0)
    ik: dict[str, Any] = {}  # stack.kinematics.IKOptions fields
    timing: dict[str, Any] = {}  # stack.timing.TimingOptions fields


class ExecutorConfig(_Section):
    following_error_deg: float = Field(3.0, gt=0)
    start_tolerance_deg: float = Field(0.5, gt=0)
    approach: bool = False
    approach_speed_fraction: float = Field(0.1, gt=0, le=1)
    stop_mode: Literal["ramp", "hold"] = "ramp"
    disable_on_stop: bool = True
    watchdog_periods: float = Field(2.0, ge=1)


class SimConfig(_Section):
    backend: str = "drake-sim"
    time_step_s: float = Field(0.001, gt=0, le=0.01)
    start: Literal["trajectory", "home"] = "trajectory"
    start_q_deg: list[float] | None = None  # explicit start pose (overrides ``start``)
    meshcat: bool = True
    options: dict[str, Any] = {}  # backend-specific (stack.sim.SimOptions fields)
    faults: list[dict[str, Any]] = []


class CellConfig(PathsConfig):
    """A paint cell: `spraystack plan` / `run` read this (see sim_configs/)."""

    cell: CellInfo = CellInfo()
    robot: RobotConfig = RobotConfig()
    planner: PlannerConfig = PlannerConfig()
    executor: ExecutorConfig = ExecutorConfig()
    sim: SimConfig = SimConfig()


def options_from(cls, values: dict[str, Any], where: str):
    """Build an options dataclass from a config mapping; one-line error for unknown keys."""
    import dataclasses

    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ConfigError(f"{where}: unknown keys {unknown} (known: {sorted(known)})")
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None
