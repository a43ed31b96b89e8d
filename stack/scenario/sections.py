"""The scenario's own sections: what names the cell, the robot and where it stands, the
planner's composition of stage options, and the jobs' settings (``deploy:``,
``virtual_cell:``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationInfo, field_validator, model_validator

from stack.errors import ConfigError
from stack.hal.faults import FaultSpec
from stack.motion.options import IKOptions, PlaceOptions, TimingOptions
from stack.options import MM, ConfigPath, Options, resolve_config_path
from stack.scenario.simulated import SimulatedBase
from stack.sim.options import DrakeSimOptions
from stack.surface.options import Pose
from stack.ttoi.options import TTOIOptions


class CellInfo(Options):
    name: str = "cell"


class RobotOptions(Options):
    """``description``: a built-in robot name (``paint6``, ``orbit6``) or a robot.yaml path
    (relative to the config file)."""

    description: str = "paint6"
    base_pose: Pose = Pose(xyz=(-1.2, 0.0, -0.35))
    place: PlaceOptions = PlaceOptions()

    @field_validator("description")
    @classmethod
    def _resolve(cls, value: str, info: ValidationInfo) -> str:
        if value.endswith((".yaml", ".yml")):
            base = (info.context or {}).get("base") if isinstance(info.context, dict) else None
            return resolve_config_path(value, base)
        from stack.motion.robot import builtin_robot_yaml

        try:
            builtin_robot_yaml(value)
        except ConfigError as exc:
            raise ValueError(str(exc)) from None
        return value

    def robot_yaml(self) -> Path:
        """The robot description file (a built-in robot's shipped robot.yaml)."""
        from stack.motion.robot import builtin_robot_yaml

        if self.description.endswith((".yaml", ".yml")):
            return Path(self.description)
        return builtin_robot_yaml(self.description)


class PlannerOptions(Options):
    ttoi: TTOIOptions = TTOIOptions()
    air_step_mm: float = Field(10.0, ge=0.1)
    # the timed trajectory must keep this clearance to the part/obstacles between poses too
    swept_clearance_mm: float = Field(5.0, ge=0)
    ik: IKOptions = IKOptions()
    timing: TimingOptions = TimingOptions()

    @field_validator("timing")
    @classmethod
    def _paints_every_pose(cls, timing: TimingOptions) -> TimingOptions:
        if timing.allow_failed_poses:
            raise ValueError(
                "allow_failed_poses: a plan paints every pose or refuses, it never skips part "
                "of the part; remove the key and move the robot (robot.base_pose, or "
                "`spraystack place`)"
            )
        return timing

    @property
    def air_step_m(self) -> float:
        return self.air_step_mm * MM

    @property
    def swept_clearance_m(self) -> float:
        return self.swept_clearance_mm * MM


class ValveTestOptions(Options):
    q_deg: list[float] | None = None  # the safe pose (None: the program's start)
    open_s: float = Field(0.5, gt=0, le=10)


class DeployOptions(Options):
    """``deploy:``: `spraystack deploy` settings."""

    directory: str = "deploy"  # the deployment directory (relative to the working directory)
    # planned trajectory (relative to the config file); None: <directory>/plan (planned if
    # missing)
    trajectory: ConfigPath | None = None
    realtime_scheduling: Literal["required", "optional"] = "required"
    reduced_speed_mm_s: float = Field(250.0, gt=0, le=250)  # ISO 10218 reduced speed
    reduced_speed_joint_fraction: float = Field(0.25, gt=0, le=1)  # of each velocity limit
    speed_overrides_pct: list[float] = [10.0, 50.0, 100.0]
    valve_test: ValveTestOptions = ValveTestOptions()
    rtt_max_ms: float = Field(20.0, gt=0)  # PLC round trip p99 above this fails the check
    # the cell runs `deploy serve` under the line PLC: `check` requires the line handshake
    serve: bool = False

    @field_validator("speed_overrides_pct")
    @classmethod
    def _percent(cls, values: list[float]) -> list[float]:
        for i, pct in enumerate(values):
            if not 0 < pct <= 100:
                raise ValueError(f"{i}: {pct} is not in (0, 100]")
        return values


class LineOptions(Options):
    """The production line around the booth, as the virtual PLC plays it: with ``auto`` a
    part arrives ``part_interval_s`` after the last one left, cycle start is raised with it
    and both drop when the stack reports cycle done."""

    auto: bool = False
    part_interval_s: float = Field(0.5, ge=0, le=600)


class VirtualCellOptions(Options):
    """``virtual_cell:``: which transports of ``hardware:`` the virtual cell serves instead
    (``replaces.<role>``: keys of that role's entry, e.g. ``{bus: {...}}``, ``{host:
    127.0.0.1, port: 15020}``), and how its simulated devices behave (``devices.<role>``:
    the settings of the simulated device of that role, typed by its simulator plugin,
    stack.scenario.simulated)."""

    replaces: dict[Literal["arm", "valve", "io"], dict[str, Any]]
    devices: SimulatedBase | None = None
    control_port: int = Field(0, ge=0, le=65535)  # localhost TCP control port (0: ephemeral)
    start_q_deg: list[float] | None = None  # where the simulated arm stands at power-on
    sim: DrakeSimOptions = DrakeSimOptions(meshcat=False)  # the simulated arm
    faults: list[FaultSpec] = []  # staged ``at_s`` after the drives were first enabled
    line: LineOptions = LineOptions()
    replay: bool = False  # record a Meshcat replay (costs host time every frame)

    @model_validator(mode="after")
    def _no_driver_swap(self) -> VirtualCellOptions:
        for role, keys in self.replaces.items():
            if "driver" in keys:
                raise ValueError(f"replaces.{role}.driver: the driver stays the same")
        return self
