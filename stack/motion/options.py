"""The motion stage's sections of the cell scenario: ``planner.ik``, ``planner.timing`` and
``robot.place`` (SI keys, as the stage takes them)."""

from __future__ import annotations

from enum import StrEnum
from typing import Literal

from pydantic import Field, model_validator

from stack.options import Options

#: smallest control period accepted (real controllers run at 0.5-12 ms)
MIN_CONTROL_PERIOD_S = 1e-4


class UnreachableSpeed(StrEnum):
    """What timing does when a stroke's gun speed cannot be held."""

    REDUCE = "reduce"  # re-time the stroke at the reachable speed (reported)
    RAISE = "raise"  # refuse the plan


class Transitions(StrEnum):
    """How timing joins one stroke to the next."""

    BLENDED = "blended"  # leave, turn and enter without stopping (one TOPP-RA per transition)
    REST_TO_REST = "rest_to_rest"  # stop at every stroke end and start again (earlier plans)


class IKOptions(Options):
    """Tolerances and tuning of :func:`stack.motion.kinematics.solve_gun_path`."""

    position_tol_m: float = Field(2e-4, gt=0)  # half-size of the TCP position box
    # max angle between gun axis and target spray direction (a 2 deg tilt moves the aim point
    # 3.5 mm at 100 mm standoff and stripes the film)
    angle_tol_deg: float = Field(1.0, gt=0, le=90)
    # stay this far inside the position limits (so the timing spline through the solutions
    # cannot overshoot them)
    joint_limit_margin_rad: float = Field(0.02, ge=0)
    trust_region_rad: float = Field(0.15, gt=0)  # max |dq| per joint between stroke poses
    air_trust_region_rad: float = Field(0.8, gt=0)  # same for air moves and stroke starts
    config_change_rad: float = Field(0.5, gt=0)  # a jump larger than this inside a stroke
    cost_weights: tuple[float, ...] | None = None  # per-joint weights of |q - q_prev|^2
    min_distance_m: float | None = Field(0.02, ge=0)  # clearance to part/obstacles; None off
    collision_check_stride: int = Field(1, ge=1)  # check clearance every k-th stroke pose
    influence_distance_m: float = Field(0.05, gt=0)  # margin over min_distance for the check
    restarts: int = Field(3, ge=0)  # random restarts after the seeded and home-seeded tries
    repair_strokes: bool = True  # re-solve a failing stroke outward from a free solution
    seed: int = 0  # RNG seed for restarts
    # 1e-3 leaves poses jittering within the axis box, which TOPP-RA answers by slowing the
    # tool (flooding the film)
    major_optimality_tol: float = Field(1e-5, gt=0)
    major_feasibility_tol: float = Field(1e-6, gt=0)
    # first hold the axis within this angle of the target; the full angle_tol_deg is only the
    # fallback where that fails (on the bound alone SNOPT rides it, tilting every pose by the
    # full tolerance with alternating sign, which stripes the film)
    axis_target_deg: float = Field(0.1, ge=0)
    # solve the small steps along a stroke / air move by Gauss-Newton on the exact target
    # (about 10x cheaper than SNOPT); SNOPT still takes every step Newton cannot
    newton_continuation: bool = True
    # a stroke the joints cannot paint at its gun speed is solved again with the gun rolled
    # about its spray axis by these angles (and the other wrist branch); the fastest kept
    replan_roll_deg: tuple[float, ...] = (-60.0, -30.0, 30.0, 60.0, 90.0, -90.0, 180.0)


class TimingOptions(Options):
    """Options of :func:`stack.motion.timing.time_joint_path`.

    ``valve_*_delay_s``: override the robot's gun spec (None: the gun's own); they are
    resolved once, by ``stack.motion.timing.resolve_valve_delays``."""

    control_period_s: float = Field(0.004, ge=MIN_CONTROL_PERIOD_S)
    valve_open_delay_s: float | None = Field(None, ge=0)
    valve_close_delay_s: float | None = Field(None, ge=0)
    limit_margin: float = Field(0.97, gt=0, le=1)  # plan at this fraction of vel/acc limits
    speed_tolerance: float = Field(0.02, gt=0, lt=1)  # relative TCP speed error when painting
    grid_per_knot: int = Field(3, ge=2, le=50)  # TOPP-RA gridpoints per spline interval
    air_tcp_speed_m_s: float | None = Field(1.5, gt=0)  # TCP speed cap on air moves
    on_unreachable_speed: UnreachableSpeed = UnreachableSpeed.REDUCE
    speed_margin: float = Field(0.995, gt=0, le=1)  # reduced speed = margin * reachable
    # skip IK failures (reported) instead of raising: for diagnostics only; a plan refuses it
    allow_failed_poses: bool = False
    transitions: Transitions = Transitions.BLENDED
    # the path acceleration of a transition is averaged over this window (an FIR filter on
    # the time-optimal profile), which bounds the jerk; 0 leaves the profile bang-bang
    jerk_time_s: float = Field(0.05, ge=0, le=1)
    # plan the joint torques (Drake's inverse dynamics, URDF effort limits) at this fraction
    # of the limits: the rest is the drives' reserve for tracking; 1 plans at the limits
    torque_margin: float = Field(0.9, gt=0, le=1)
    torque_limits: bool = True  # off: joint velocity and acceleration limits only


class PlaceOptions(Options):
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
    def _ordered(self) -> PlaceOptions:
        for key in ("x_m", "y_m", "z_m", "yaw_deg"):
            v = getattr(self, key)
            if v is not None and not v[0] < v[1]:
                raise ValueError(f"{key}: lower bound must be < upper, got {list(v)}")
        return self
