"""Options of the simulated cell (all SI: s, rad, m, kg)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from stack.errors import ConfigError
from stack.sim.faults import Fault

#: Position-loop natural frequency (Hz) of the default gains: ω = 2π·20 rad/s.
DEFAULT_BANDWIDTH_HZ = 20.0


def period_fits_step(period_s: float, step_s: float) -> bool:
    """True if a control period is a whole number (>= 1) of plant steps: the simulator steps
    in lock-step with the executor and cannot cycle otherwise."""
    steps = round(period_s / step_s)
    return steps >= 1 and abs(steps * step_s - period_s) <= 1e-9


@dataclass(frozen=True)
class SimOptions:
    """How the Drake cell is built and how its devices behave.

    Gains are those of Drake's ``InverseDynamicsController`` (acceleration units: the PD
    output is multiplied by the mass matrix), the same for every joint unless given per joint.
    Defaults: critically damped, ω = 2π·20 Hz (``kp`` = ω², ``kd`` = 2ω); see docs/sim.md.
    """

    time_step_s: float = 0.001  # discrete MultibodyPlant step
    kp: float | tuple[float, ...] = (2 * math.pi * DEFAULT_BANDWIDTH_HZ) ** 2  # 1/s²
    kd: float | tuple[float, ...] = 2 * (2 * math.pi * DEFAULT_BANDWIDTH_HZ)  # 1/s
    ki: float | tuple[float, ...] = 0.0  # 1/s³
    acceleration_feedforward: bool = True  # a_d from the interpolated set-point stream
    effort_limit_scale: float = 1.0  # × URDF effort limits (torque saturation)
    unmodelled_payload_kg: float = 0.0  # point mass at the TCP, absent from the control model
    # valve: None = the robot description's gun spec
    valve_open_delay_s: float | None = None
    valve_close_delay_s: float | None = None
    valve_monitor_margin_s: float | None = 0.1  # fault if not in position delay + margin after
    # drives: own following-error window (a CiA 402 drive faults and brakes beyond it)
    drive_following_error_rad: float | None = 0.2
    estop_power_off_delay_s: float = 0.5  # category-1 stop: drives lose power after this
    workpiece_collision: bool = False  # add the part as collision geometry (tiled convex)
    # deposition
    deposition_chunk_s: float = 0.25  # accumulate film every this much simulated time
    deposition_occlusion: bool = True  # the part shadows itself (ray cast)
    # Meshcat replay (loopback web server only while the backend lives)
    meshcat: bool = False
    meshcat_fps: float = 30.0
    faults: tuple[Fault, ...] = ()

    def __post_init__(self) -> None:
        for name in ("time_step_s", "effort_limit_scale", "deposition_chunk_s", "meshcat_fps"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigError(f"SimOptions.{name} must be > 0, got {value!r}")
        for name in (
            "valve_open_delay_s",
            "valve_close_delay_s",
            "valve_monitor_margin_s",
            "drive_following_error_rad",
        ):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"SimOptions.{name} must be >= 0 or None, got {value!r}")
        if self.unmodelled_payload_kg < 0 or self.estop_power_off_delay_s < 0:
            raise ConfigError("SimOptions: payload and E-stop delay must be >= 0")
        object.__setattr__(self, "faults", tuple(self.faults))


class DrakeSimOptions(BaseModel):
    """``hardware.<role>: {driver: drake-sim, ...}``: the ``sim:`` section's keys."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    time_step_s: float = Field(0.001, gt=0, le=0.01)
    start: Literal["trajectory", "home"] = "trajectory"
    start_q_deg: list[float] | None = None  # explicit start pose (overrides ``start``)
    meshcat: bool = True
    options: dict[str, Any] = {}  # stack.sim.SimOptions fields
    faults: list[dict[str, Any]] = []

    @model_validator(mode="after")
    def _check(self) -> DrakeSimOptions:
        """Refuse what the simulator would refuse, before a plan is spent on it."""
        if self.options or self.faults:
            self.sim_options()
        return self

    def control_period_problem(self, period_s: float, key: str = "sim") -> str | None:
        """Why a control period does not suit this simulator (it steps a whole number of
        plant steps per period), or None. Drivers with such a constraint offer this method."""
        if period_fits_step(period_s, self.time_step_s):
            return None
        return f"is not an integer multiple of {key}.time_step_s ({self.time_step_s} s)"

    def sim_options(self, replay: bool = True, realtime: bool = False) -> SimOptions:
        """The simulator's options (checked: one-line errors naming ``sim.options.<key>``)."""
        from stack.config import options_from, sim_faults

        for key in ("time_step_s", "meshcat", "faults"):  # set from the section itself
            if key in self.options:
                raise ConfigError(f"sim.options.{key}: set sim.{key} instead")
        values = {
            **self.options,
            "time_step_s": self.time_step_s,
            "meshcat": bool(self.meshcat and replay),
            "faults": sim_faults(self.faults),
        }
        if realtime:
            # In real time the film is computed after the run from the recorded simulated
            # TCP samples, so its few-millisecond chunks never land inside a control cycle.
            values["deposition_chunk_s"] = 1e9
        return options_from(SimOptions, values, "sim.options")
