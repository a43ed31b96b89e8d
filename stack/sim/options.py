"""Options of the Drake-simulated cell (``hardware.<role>: {driver: drake-sim, ...}``, or the
``sim:`` shorthand): the one home of ``time_step_s``, ``meshcat`` and the simulator's device
behaviour (all SI: s, rad, m, kg)."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, field_validator

from stack.hal.faults import FaultKind, FaultSpec, check_faults
from stack.options import Options

#: Position-loop natural frequency (Hz) of the default gains: ω = 2π·20 rad/s.
DEFAULT_BANDWIDTH_HZ = 20.0

#: what the simulated cell can stage (stack.hal.faults)
SIM_FAULTS = frozenset(
    {
        FaultKind.JOINT_LAG,
        FaultKind.JOINT_STICK,
        FaultKind.VALVE_STUCK_CLOSED,
        FaultKind.ESTOP,
        FaultKind.DOOR_OPEN,
        FaultKind.PRESSURE_DROP,
    }
)

Gain = float | tuple[float, ...]


def period_fits_step(period_s: float, step_s: float) -> bool:
    """True if a control period is a whole number (>= 1) of plant steps: the simulator steps
    in lock-step with the executor and cannot cycle otherwise."""
    steps = round(period_s / step_s)
    return steps >= 1 and abs(steps * step_s - period_s) <= 1e-9


class SimOptions(Options):
    """How the simulated devices behave (``options:`` of drake-sim).

    Gains are those of Drake's ``InverseDynamicsController`` (acceleration units: the PD
    output is multiplied by the mass matrix), the same for every joint unless given per joint.
    Defaults: critically damped, ω = 2π·20 Hz (``kp`` = ω², ``kd`` = 2ω); see docs/sim.md.
    """

    kp: Gain = (2 * math.pi * DEFAULT_BANDWIDTH_HZ) ** 2  # 1/s²
    kd: Gain = 2 * (2 * math.pi * DEFAULT_BANDWIDTH_HZ)  # 1/s
    ki: Gain = 0.0  # 1/s³
    acceleration_feedforward: bool = True  # a_d from the interpolated set-point stream
    effort_limit_scale: float = Field(1.0, gt=0)  # × URDF effort limits (torque saturation)
    unmodelled_payload_kg: float = Field(0.0, ge=0)  # point mass at the TCP, not in the model
    # valve: None = the robot description's gun spec (the valve's *physical* delays)
    valve_open_delay_s: float | None = Field(None, ge=0)
    valve_close_delay_s: float | None = Field(None, ge=0)
    valve_monitor_margin_s: float | None = Field(0.1, ge=0)  # fault if not in position by then
    # drives: own following-error window (a CiA 402 drive faults and brakes beyond it)
    drive_following_error_rad: float | None = Field(0.2, ge=0)
    estop_power_off_delay_s: float = Field(0.5, ge=0)  # category-1 stop: power off after this
    workpiece_collision: bool = False  # add the part as collision geometry (tiled convex)
    deposition_chunk_s: float = Field(0.25, gt=0)  # accumulate film every this much sim time
    deposition_occlusion: bool = True  # the part shadows itself (ray cast)
    meshcat_fps: float = Field(30.0, gt=0)


class DrakeSimOptions(Options):
    """The drake-sim driver's entry: plant step, start pose, replay, behaviour, faults."""

    time_step_s: float = Field(0.001, gt=0, le=0.01)  # discrete MultibodyPlant step
    start: Literal["trajectory", "home"] = "trajectory"
    start_q_deg: list[float] | None = None  # explicit start pose (overrides ``start``)
    meshcat: bool = True  # record a Meshcat replay (a loopback server only while it lives)
    options: SimOptions = SimOptions()
    faults: list[FaultSpec] = []

    @field_validator("faults")
    @classmethod
    def _stageable(cls, faults: list[FaultSpec]) -> list[FaultSpec]:
        check_faults(faults, SIM_FAULTS, "the simulated cell")
        return faults

    def control_period_problem(self, period_s: float, key: str = "sim") -> str | None:
        """Why a control period does not suit this simulator (it steps a whole number of
        plant steps per period), or None."""
        if period_fits_step(period_s, self.time_step_s):
            return None
        return f"is not an integer multiple of {key}.time_step_s ({self.time_step_s} s)"
