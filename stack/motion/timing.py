"""Time a joint path: constant gun speed where paint lands, time-optimal (TOPP-RA) elsewhere.

The program is cut at the *paint edges* (the first and last valve-on pose of every stroke)
into pieces:

* a **stroke** piece (edge to edge of one stroke) flies at the stroke's target speed v(s):
  splined in joint space over the TCP arc length s, its path speed is sd = sigma v / |dp/ds|,
  with sigma = 1 unless the joints cannot hold v anywhere on it (velocity, acceleration or
  torque limit); then the whole stroke is flown at the largest uniform sigma they allow (no
  local dip, so no stripe in the film), and a :class:`SpeedIssue` says which stroke, how
  much slower and what limits it. The limits of a constant-speed stroke are closed-form in
  sigma (qd ~ sigma, qdd and the dynamic torque ~ sigma^2), so no iteration is needed.
* a **transition** (``planner.timing.transitions: blended``, the default) joins one stroke's
  paint edge to the next one's: lead-out, retract, air move, approach and lead-in are one
  C1 joint spline (its end tangents are the strokes' own) timed by TOPP-RA from the one
  stroke's edge speed to the other's, with joint velocity, acceleration and torque limits
  and the air TCP speed cap, so the gun turns without stopping. Its path acceleration is
  then averaged over ``jerk_time_s`` (an FIR filter: same duration, same limits for
  constant bounds, jerk bounded), with the edge speed held over half a window at each end
  so the filter never reaches into the painted part. A transition TOPP-RA cannot blend
  is flown rest-to-rest instead (reported); ``transitions: rest_to_rest`` does so always:
  lead-out to rest at the stroke end, air move from rest to rest, lead-in from rest to
  the edge speed (the lead-in and lead-out then capped at the stroke speed, as before).
  A lead-in too short to reach the edge speed lowers that stroke's sigma.

Joint torques are tau = a(s) sdd + b(s) sd^2 + c(s) with a = M(q) q', b = M(q) q'' + C(q, q')
q', c = -tau_g(q) from Drake's plant (toppra's ``JointTorqueConstraint`` form, evaluated at
the gridpoints only, one Drake pass per gridpoint); limits are the URDF efforts times
``torque_margin``. A pose whose gravity load alone exceeds that is refused, naming the joint.

The painted part of a stroke depends only on the stroke's joint solution, not on the tour:
a :class:`TimingCache` times it once for every tour order, and a reversed stroke reuses it
mirrored (velocity, acceleration and rigid-body torque limits are symmetric in time).

After timing, the program is sampled at the control period and verified: joint position,
velocity, acceleration and torque limits, and TCP speed within ``speed_tolerance`` of v on
every painted sample.

Units: metres, seconds, radians, newton-metres.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import time
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from stack.errors import PlanningError
from stack.motion.kinematics import JointPath
from stack.motion.options import TimingOptions, Transitions, UnreachableSpeed
from stack.motion.robot import RobotModel
from stack.motion.trajectory import ValveDelays, ValveEvent, valve_command
from stack.surface.raster import GunPath

logging.getLogger("toppra").setLevel(logging.ERROR)

#: most control-period samples a program may have (2.2 h at 4 ms): more means a typo
#: (a control period in s instead of ms, a gun speed or joint limit off by orders of magnitude)
MAX_SAMPLES = 2_000_000
_CHUNK = 100_000  # samples per block in the dense checks (bounds their memory)
#: metres of path parameter per radian of joint motion on air moves (the TCP barely moves
#: when the arm only turns the gun: the joints then set the pace of the spline)
_AIR_RAD_M = 0.1


class SegmentKind(StrEnum):
    STROKE = "stroke"  # the gun over a stroke (painting where the valve is open)
    AIR = "air"  # an air move between strokes, from rest to rest
    TRANSITION = "transition"  # lead-out, air move and lead-in flown without stopping


class TransitionKind(StrEnum):
    """What a transition joins (the report's transition time per kind)."""

    TURNAROUND = "turnaround"  # the next stroke of the same patch
    BETWEEN_PATCHES = "between_patches"  # the first stroke of another patch
    HOME = "home"  # the program's start or end (home, or rest at the first / last stroke)


@dataclass(frozen=True)
class SpeedIssue:
    """Stroke where the target speed cannot be held on the painted part."""

    stroke: int
    patch: int
    arc_position_m: float  # worst point, measured from the start of the painted part
    target_speed_m_s: float
    achieved_speed_m_s: float  # the most the limits allow at the worst point
    shortfall_fraction: float  # 1 - achieved / target
    reachable_speed_m_s: float  # constant speed that can be held over the painted part
    limiting: str  # what limits it (joint velocity / acceleration / torque of a joint)
    retimed: bool  # stroke was re-timed at the reachable speed

    def to_dict(self) -> dict:
        out = {k: getattr(self, k) for k in self.__dataclass_fields__}
        out["message"] = self.message()
        return out

    def message(self) -> str:
        """One line for people, speeds in mm/s, e.g. ``stroke 12 (patch 0): 711 mm/s wanted,
        583 mm/s reachable (velocity limit of joint_4); ...``."""
        want, reach = 1e3 * self.target_speed_m_s, 1e3 * self.reachable_speed_m_s
        text = (
            f"stroke {self.stroke} (patch {self.patch}): {want:.0f} mm/s wanted, "
            f"{reach:.0f} mm/s reachable ({self.limiting}); worst "
            f"{1e3 * self.arc_position_m:.0f} mm into the painted part, where it got "
            f"{1e3 * self.achieved_speed_m_s:.0f} mm/s (-{100 * self.shortfall_fraction:.1f} %)"
        )
        if self.retimed:
            text += (
                f"; re-timed at {reach:.0f} mm/s, so its film is about "
                f"{self.target_speed_m_s / self.reachable_speed_m_s:.2g}x the planned"
            )
        return text


@dataclass(frozen=True)
class SegmentTiming:
    """One piece of the program: a stroke (paint edge to paint edge when blended, rest to
    rest otherwise), an air move (rest to rest) or a blended transition."""

    kind: SegmentKind
    stroke: int  # -1 for air moves and transitions
    pose_start: int  # first pose index (into the gun / joint path)
    pose_stop: int  # last pose index (inclusive)
    t_start_s: float
    duration_s: float
    speed_scale: float  # commanded / target speed (1 unless re-timed)
    gridpoints: int
    transition: str = ""  # TransitionKind of an air move or transition


@dataclass(frozen=True)
class TimingReport:
    """Verification of a timed trajectory sampled at the control period."""

    cycle_time_s: float
    spray_time_s: float
    path_length_m: dict
    samples: int
    painted_samples: int
    tool_speed_within_tol_fraction: float
    speed_tolerance: float
    joint_limits_ok: bool
    position_ok: bool
    max_velocity_ratio: tuple[float, ...]  # max |qd| / limit per joint
    max_acceleration_ratio: tuple[float, ...]
    speed_issues: tuple[SpeedIssue, ...]
    warnings: tuple[str, ...]
    skipped_poses: tuple[int, ...]
    seconds: float
    transitions: dict = field(default_factory=dict)  # mode, time total and per kind
    peak_torque_fraction: tuple[float, ...] = ()  # max |tau| / effort limit (empty: none)
    gravity_torque_fraction: tuple[float, ...] = ()  # max |tau_g| / effort limit
    max_jerk_rad_s3: tuple[float, ...] = ()
    # painted samples within the tolerance of the speed actually commanded (a slowed stroke
    # counts here at its slower speed, and against tool_speed_within_tol_fraction)
    tool_speed_within_tol_of_commanded_fraction: float = 1.0

    @property
    def tool_speed_within_2pct_fraction(self) -> float:
        return self.tool_speed_within_tol_fraction

    def to_dict(self) -> dict:
        return {
            "cycle_time_s": self.cycle_time_s,
            "spray_time_s": self.spray_time_s,
            "path_length_m": dict(self.path_length_m),
            "samples": self.samples,
            "painted_samples": self.painted_samples,
            "tool_speed_within_tol_fraction": self.tool_speed_within_tol_fraction,
            "tool_speed_within_tol_of_commanded_fraction": (
                self.tool_speed_within_tol_of_commanded_fraction
            ),
            "speed_tolerance": self.speed_tolerance,
            "joint_limits_ok": self.joint_limits_ok,
            "position_ok": self.position_ok,
            "max_velocity_ratio": list(self.max_velocity_ratio),
            "max_acceleration_ratio": list(self.max_acceleration_ratio),
            "peak_torque_fraction": list(self.peak_torque_fraction),
            "gravity_torque_fraction": list(self.gravity_torque_fraction),
            "max_jerk_rad_s3": list(self.max_jerk_rad_s3),
            "transitions": dict(self.transitions),
            "speed_issues": [s.to_dict() for s in self.speed_issues],
            "slowed_strokes": [
                {
                    "stroke": s.stroke,
                    "patch": s.patch,
                    "speed_fraction": s.reachable_speed_m_s / s.target_speed_m_s,
                    "film_factor": s.target_speed_m_s / s.reachable_speed_m_s,
                    "limiting": s.limiting,
                }
                for s in self.speed_issues
                if s.retimed
            ],
            "warnings": list(self.warnings),
            "skipped_poses": list(self.skipped_poses),
            "seconds": self.seconds,
        }


@dataclass
class TimedTrajectory:
    """The timed program sampled at ``control_period_s`` (sample k at k * period)."""

    joint_names: tuple[str, ...]
    control_period_s: float
    time_s: np.ndarray  # (K,)
    q: np.ndarray  # (K, n) rad
    qd: np.ndarray  # (K, n) rad/s
    qdd: np.ndarray  # (K, n) rad/s^2
    valve_open: np.ndarray  # (K,) bool: valve command state
    tcp_position_m: np.ndarray  # (K, 3)
    tcp_speed_m_s: np.ndarray  # (K,)
    target_speed_m_s: np.ndarray  # (K,) commanded TCP speed on painted samples, nan elsewhere
    stroke_id: np.ndarray  # (K,) stroke of the pose the sample is at, -1 on air moves
    painted: np.ndarray  # (K,) bool: gun over the painted part of a stroke
    valve_events: tuple[ValveEvent, ...]
    segments: tuple[SegmentTiming, ...]
    report: TimingReport = field(repr=False)
    valve_delays: ValveDelays = ValveDelays()  # what the valve events were advanced by
    torque_nm: np.ndarray | None = None  # (K, n) planned joint torque (rigid-body model)
    tcp_axis: np.ndarray | None = None  # (K, 3) spray direction
    joins: tuple[tuple[float, float], ...] = ()  # (start, end) s of each join (time_joint_path)

    def join_at(self, t: float) -> int | None:
        """The join (stroke edge to stroke edge) under way at time t, if any."""
        for i, (a, b) in enumerate(self.joins):
            if a - 1e-9 <= t <= b + 1e-9:
                return i
        return None

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1]) if len(self.time_s) else 0.0


# ---------------------------------------------------------------- paths and dynamics
@functools.cache
def _path_classes():
    """The geometric path classes (toppra's base class, imported on first use: it imports
    matplotlib)."""
    from scipy.interpolate import CubicSpline
    from toppra.interpolator import AbstractGeometricPath

    class Path(AbstractGeometricPath):
        """A joint-space cubic spline over its knots, optionally bent near its ends so that
        its second derivative there is a given one (``curvature``: {end: q''}) while its
        value and slope stay: then it joins a stroke's spline with continuous acceleration."""

        def __init__(self, ss, qs, bc_type="not-a-knot", curvature=None):
            if len(ss) == 2 and bc_type == "not-a-knot":
                bc_type = "natural"
            self.spline = CubicSpline(ss, qs, bc_type=bc_type)
            self.ss = np.asarray(ss, float)
            self._dof = qs.shape[1]
            self.bends = []  # (origin, direction, reach, coefficient)
            length = float(self.ss[-1] - self.ss[0])
            for end, want in (curvature or {}).items():
                s0, sign = (self.ss[0], 1.0) if end == 0 else (self.ss[-1], -1.0)
                reach = min(0.3 * length, _BEND_M)
                if reach > 0:
                    c = 0.5 * (np.asarray(want, float) - self.spline(s0, 2))
                    self.bends.append((s0, sign, reach, c))

        def __call__(self, s, order=0):
            out = self.spline(s, order)
            for s0, sign, reach, c in self.bends:
                x = sign * (np.asarray(s, float) - s0)
                out = out + np.multiply.outer(_bend(x, reach, order) * sign**order, c)
            return out

        @property
        def dof(self):
            return self._dof

        @property
        def path_interval(self):
            return np.array([self.ss[0], self.ss[-1]])

    class Sub(AbstractGeometricPath):
        """A path restricted to [a, b] of its parameter (toppra checks the grid's ends)."""

        def __init__(self, path, a, b):
            self.path, self.interval = path, np.array([a, b], float)

        def __call__(self, s, order=0):
            return self.path(s, order)

        @property
        def dof(self):
            return self.path.dof

        @property
        def path_interval(self):
            return self.interval

    return Path, Sub


#: how far along a transition its end is bent to meet the stroke's curvature (m of path)
_BEND_M = 0.03


def _bend(x: np.ndarray, reach: float, order: int) -> np.ndarray:
    """phi(x) = x^2 (1 - x/reach)^3 on [0, reach], 0 elsewhere, or its derivative: 0 and flat
    at 0 with phi'' = 2 there, gone to the second derivative at ``reach``."""
    x = np.asarray(x, float)
    inside = (x >= 0) & (x <= reach)
    u = np.clip(x / reach, 0.0, 1.0)
    w = 1.0 - u
    if order == 0:
        v = x * x * w**3
    elif order == 1:
        v = 2 * x * w**3 - 3 * x * x * w**2 / reach
    else:
        v = 2 * w**3 - 12 * x * w**2 / reach + 6 * x * x * w / reach**2
    return np.where(inside, v, 0.0)


def _Path(ss, qs, bc_type="not-a-knot", curvature=None):
    return _path_classes()[0](ss, qs, bc_type, curvature)


def _SubPath(path, a, b):
    return _path_classes()[1](path, a, b)


class PathDynamics:
    """Joint torques along a path from Drake's rigid-body model (the gun's mass is in it:
    the URDF's gun link or robot.yaml's ``tool.mass_kg``) and the URDF effort limits."""

    def __init__(self, model: RobotModel):
        from stack.motion.plant import urdf_effort_limits

        self.model = model
        self.plant = model.plant
        self.ctx = model._ctx()  # the model's own context (a new one costs ~0.1-0.3 s)
        efforts = urdf_effort_limits(model.description.model_urdf_path)
        self.limits = np.array([efforts.get(n, math.inf) for n in model.joint_names], float)

    @property
    def active(self) -> bool:
        return bool(np.any(np.isfinite(self.limits)))

    def coefficients(self, q: np.ndarray, qs: np.ndarray, qss: np.ndarray):
        """(a, b, c), each (N, n), of tau = a sdd + b sd^2 + c at the given path points."""
        plant, ctx = self.plant, self.ctx
        n = len(q)
        a, b, c = (np.empty_like(q) for _ in range(3))
        zero = np.zeros(q.shape[1])
        for i in range(n):
            plant.SetPositions(ctx, q[i])
            plant.SetVelocities(ctx, qs[i])
            M = plant.CalcMassMatrix(ctx)
            bias = plant.CalcBiasTerm(ctx)
            g = plant.CalcGravityGeneralizedForces(ctx)
            a[i] = M @ qs[i]
            b[i] = M @ qss[i] + bias
            c[i] = -g
        plant.SetVelocities(ctx, zero)
        return a, b, c

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """(N, n) joint torques that hold the arm still at the configurations ``q``."""
        out = np.empty_like(q)
        for i in range(len(q)):
            self.plant.SetPositions(self.ctx, q[i])
            out[i] = -self.plant.CalcGravityGeneralizedForces(self.ctx)
        return out


def _torque_constraint(coef, limits: np.ndarray):
    """toppra's ``JointTorqueConstraint`` with the coefficients already evaluated at the
    gridpoints (its own calls inverse dynamics three times per gridpoint, from Python)."""
    from toppra.constraint import JointTorqueConstraint

    class Torque(JointTorqueConstraint):
        def compute_constraint_params(self, path, gridpoints):
            a, b, c = coef
            if len(gridpoints) != len(a):
                raise ValueError("torque coefficients computed for another grid")
            dof = a.shape[1]
            F = np.vstack([np.eye(dof), -np.eye(dof)])
            g = np.concatenate([self.tau_lim[:, 1], -self.tau_lim[:, 0]])
            return a, b, c, F, g, None, None

    finite = np.where(np.isfinite(limits), limits, 1e12)
    return Torque(None, np.column_stack([-finite, finite]), np.zeros(len(limits)))


def _speed_cap(xmax: np.ndarray, xmin: np.ndarray | None = None):
    """toppra first-order constraint: xmin <= x = sd^2 <= xmax at every gridpoint (the
    xbound of the brief: a tool-speed bound as a bound on the squared path speed)."""
    from toppra.constraint import LinearConstraint

    lo = np.zeros_like(xmax) if xmin is None else xmin

    class SpeedCap(LinearConstraint):
        def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
            if len(gridpoints) != len(xmax):
                raise ValueError("speed cap built for another grid")
            return None, None, None, None, None, None, np.column_stack([lo, xmax])

    return SpeedCap()


def _tcp_ps_norm(model: RobotModel, path, grid: np.ndarray) -> np.ndarray:
    """|dp_tcp/ds| at the gridpoints (translational Jacobian times dq/ds)."""
    _, v = model.tcp_motion(path(grid), path(grid, 1))
    return np.linalg.norm(v, axis=1)


def _grid(ss: np.ndarray, per_knot: int, min_points: int = 100) -> np.ndarray:
    """Gridpoints: every knot plus ``per_knot - 1`` points in between (more on short paths)."""
    per_knot = max(2, int(per_knot), int(math.ceil((min_points - 1) / (len(ss) - 1))))
    parts = [np.linspace(ss[i], ss[i + 1], per_knot + 1)[:-1] for i in range(len(ss) - 1)]
    return np.concatenate(parts + [ss[-1:]])


def _sub_grid(full: np.ndarray, a: float, b: float) -> np.ndarray:
    """The gridpoints of ``full`` inside [a, b], with a and b themselves."""
    inner = full[(full > a + 1e-12) & (full < b - 1e-12)]
    return np.concatenate([[a], inner, [b]])


# ---------------------------------------------------------------- time laws
class _GridLaw:
    """Path speed sd at gridpoints, constant path acceleration in between (toppra's
    ``ParametrizeConstAccel``)."""

    def __init__(self, grid: np.ndarray, sd: np.ndarray):
        self.grid, self.sd = np.asarray(grid, float), np.maximum(np.asarray(sd, float), 0.0)
        ds = np.diff(self.grid)
        self.us = 0.5 * (self.sd[1:] ** 2 - self.sd[:-1] ** 2) / ds
        dt = 2.0 * ds / (self.sd[:-1] + self.sd[1:])
        self.ts = np.concatenate([[0.0], np.cumsum(dt)])
        self.duration = float(self.ts[-1])

    def at(self, t: np.ndarray):
        """(s, sd, sdd) at piece times t."""
        i = np.clip(np.searchsorted(self.ts, t, side="right") - 1, 0, len(self.us) - 1)
        dt = t - self.ts[i]
        u = self.us[i]
        sd = self.sd[i] + u * dt
        s = self.grid[i] + self.sd[i] * dt + 0.5 * u * dt * dt
        return np.minimum(s, self.grid[-1]), np.maximum(sd, 0.0), u

    def t_at(self, s: float) -> float:
        i = int(np.clip(np.searchsorted(self.grid, s, side="right") - 1, 0, len(self.us) - 1))
        d = s - self.grid[i]
        v, u = self.sd[i], self.us[i]
        if abs(u) < 1e-12:
            tau = d / v if v > 0 else 0.0
        else:
            tau = (-v + math.sqrt(max(0.0, v * v + 2.0 * u * d))) / u
        return float(self.ts[i] + tau)


class _SampledLaw:
    """Path position, speed and acceleration on a uniform time grid, the acceleration
    linear in between (the jerk-filtered profile)."""

    def __init__(self, h: float, s: np.ndarray, sd: np.ndarray, sdd: np.ndarray):
        self.h, self.s, self.sd, self.sdd = h, s, sd, sdd
        self.duration = h * (len(s) - 1)

    def at(self, t: np.ndarray):
        x = np.asarray(t, float) / self.h
        i = np.clip(np.floor(x).astype(int), 0, len(self.s) - 2)
        tau = (x - i) * self.h
        a0, a1 = self.sdd[i], self.sdd[i + 1]
        j = (a1 - a0) / self.h
        s = self.s[i] + self.sd[i] * tau + 0.5 * a0 * tau**2 + j * tau**3 / 6
        sd = self.sd[i] + a0 * tau + 0.5 * j * tau**2
        return np.minimum(s, self.s[-1]), np.maximum(sd, 0.0), a0 + j * tau

    def t_at(self, s: float) -> float:
        k = int(np.clip(np.searchsorted(self.s, s, side="left"), 1, len(self.s) - 1))
        s0, s1 = self.s[k - 1], self.s[k]
        f = 0.0 if s1 <= s0 else (s - s0) / (s1 - s0)
        return float((k - 1 + min(max(f, 0.0), 1.0)) * self.h)


def _jerk_filtered(law: _GridLaw, window: float, h: float, cruise0: bool, cruise1: bool):
    """``law`` with its path acceleration averaged over ``window`` (a box FIR filter, as
    jerk-limiting controllers do): the jerk is then bounded by twice the largest acceleration
    over the window; speed and acceleration stay within the envelope of the unfiltered ones
    nearby. A rest end gains half a window. A cruise end (a paint edge) keeps its time and
    its speed exactly: beyond it the motion is taken to go on as it ends, what is left of a
    mismatch is taken out linearly over the first / last window, and the distance is kept
    by a smooth bump in the middle, so the piece meets the stroke where and as it should.
    None if that would bend the profile by more than 5 % (then it is left as it is)."""
    m = max(2, int(round(window / h)))
    h = window / m
    half = window / 2
    D, s_a, L = law.duration, float(law.grid[0]), float(law.grid[-1] - law.grid[0])
    sd0, sd1 = float(law.sd[0]), float(law.sd[-1])
    t0 = 0.0 if cruise0 else -half
    t1 = D if cruise1 else D + half
    n = int(math.ceil((t1 - t0) / h - 1e-9))
    h = (t1 - t0) / n
    t = t0 + h * np.arange(n + 1)
    # beyond a cruise end the motion goes on as it ends; beyond a rest end it stays at rest
    u0 = float(law.us[0]) if cruise0 else 0.0
    u1 = float(law.us[-1]) if cruise1 else 0.0

    def s_ext(tt):
        s, _, _ = law.at(np.clip(tt, 0.0, D))
        a, b = np.minimum(tt, 0.0), np.maximum(tt - D, 0.0)
        return s + sd0 * a + 0.5 * u0 * a * a + sd1 * b + 0.5 * u1 * b * b

    def sd_ext(tt):
        _, sd, _ = law.at(np.clip(tt, 0.0, D))
        return np.where(tt < 0, sd0 + u0 * tt, np.where(tt > D, sd1 + u1 * (tt - D), sd))

    sd_f = (s_ext(t + half) - s_ext(t - half)) / window
    sdd_f = (sd_ext(t + half) - sd_ext(t - half)) / window
    top = max(float(np.max(law.sd)), 1e-9)
    for cruise, i, want, sign in ((cruise0, 0, sd0, 1.0), (cruise1, -1, sd1, -1.0)):
        if not cruise:
            continue
        d = want - sd_f[i]
        if abs(d) > 0.05 * top:
            return None
        x = (t - t0) / window if sign > 0 else (t1 - t) / window
        ramp = np.clip(1.0 - x, 0.0, 1.0)
        sd_f = sd_f + d * ramp
        sdd_f = sdd_f - sign * d / window * (x < 1.0)
    # positions by integrating the speed and its (piecewise linear) acceleration
    ds = 0.5 * h * (sd_f[1:] + sd_f[:-1]) + h * h * (sdd_f[:-1] - sdd_f[1:]) / 12
    s_f = np.concatenate([[0.0], np.cumsum(ds)])
    e, span = L - s_f[-1], t1 - t0  # the distance still owed, made up in the middle
    x = (t - t0) / span
    sd_f = sd_f + e * 30 * x * x * (1 - x) ** 2 / span
    sdd_f = sdd_f + e * 60 * x * (1 - x) * (1 - 2 * x) / span**2
    s_f = s_f + e * (10 * x**3 - 15 * x**4 + 6 * x**5)
    if np.any(sd_f < -1e-9):
        return None
    return _SampledLaw(h, s_a + s_f, np.maximum(sd_f, 0.0), sdd_f)


# ---------------------------------------------------------------- pieces
@dataclass
class _Piece:
    kind: SegmentKind
    stroke: int  # STROKE pieces; -1 else
    path: object
    knot_s: np.ndarray  # parameter of the knots
    knot_pose: np.ndarray  # pose index of each knot
    grid: np.ndarray
    sd0: float = 0.0  # path speed at the start / end (edge speed or 0)
    sd1: float = 0.0
    cap: np.ndarray | None = None  # TCP speed cap at the gridpoints (inf: none)
    target: np.ndarray | None = None  # stroke target speed at the gridpoints
    paint_spans: list = field(default_factory=list)  # [(s0, s1)]
    scale: float = 1.0
    ps: np.ndarray | None = None  # |dp/ds| at the gridpoints
    coef: tuple | None = None  # torque coefficients (a, b, c) at the gridpoints
    hold: np.ndarray | None = None  # gridpoints where the edge speed is held (jerk filter)
    law: object = None
    t0: float = 0.0
    transition: str = ""
    blended_from: int = -1  # >= 0: a rest-to-rest piece standing in for a failed blend
    join: int = -1  # which join (stroke edge to stroke edge, 0: from the start) it is in

    @property
    def duration(self) -> float:
        return self.law.duration

    @property
    def pose_start(self) -> int:
        return int(self.knot_pose[0])

    @property
    def pose_stop(self) -> int:
        return int(self.knot_pose[-1])

    def poses_at(self, s: np.ndarray) -> np.ndarray:
        """The pose nearest to each path position (for the per-sample stroke id)."""
        i = np.clip(np.searchsorted(self.knot_s, s), 1, len(self.knot_s) - 1)
        nearer = (s - self.knot_s[i - 1]) < (self.knot_s[i] - s)
        return self.knot_pose[np.where(nearer, i - 1, i)]


@dataclass
class _StrokeRun:
    """The kept poses of one stroke, splined over the TCP arc length."""

    stroke: int
    poses: np.ndarray  # pose indices in program order
    ss: np.ndarray  # TCP arc length at the poses
    path: object
    on: np.ndarray  # valve on per pose
    v: np.ndarray  # target speed per pose
    paint: object = None  # _PaintData when the stroke paints
    scale: float = 1.0  # commanded / target speed
    limit: str = ""  # what set a scale below 1
    q: np.ndarray | None = None  # joint positions at the poses

    @property
    def painted(self) -> bool:
        return bool(self.on.any())

    @property
    def e0(self) -> int:  # index of the first paint-edge pose
        return int(np.argmax(self.on))

    @property
    def e1(self) -> int:
        return int(len(self.on) - 1 - np.argmax(self.on[::-1]))


@dataclass
class _PaintData:
    """The painted part of one stroke (paint edge to paint edge): grid, geometry, torque
    coefficients, target speed and the uniform speed scale its limits allow."""

    grid: np.ndarray
    ps: np.ndarray
    qs: np.ndarray
    qss: np.ndarray
    coef: tuple | None
    target: np.ndarray
    spans: list
    sigma: float  # largest uniform scale of the target speed the limits allow (capped at 1)
    limiting: str
    worst_s: float  # where sigma is set

    def mirrored(self, L: float) -> _PaintData:
        """The same stroke flown backwards (parameter s -> L - s)."""
        c = None
        if self.coef is not None:
            a, b, cc = self.coef
            c = (-a[::-1], b[::-1], cc[::-1])
        return _PaintData(
            (L - self.grid)[::-1], self.ps[::-1], -self.qs[::-1], self.qss[::-1], c,
            self.target[::-1], [(L - b, L - a) for a, b in self.spans[::-1]], self.sigma,
            self.limiting, L - self.worst_s,
        )  # fmt: skip


def _stroke_sigma(
    model, grid, ps, qs, qss, coef, target, vel, acc, tau_max, names
) -> tuple[float, str, float]:
    """Largest sigma <= 1 for which flying ``target`` x sigma at every gridpoint keeps the
    joint velocity, acceleration and torque limits (closed form: qd ~ sigma, qdd and the
    dynamic torque ~ sigma^2); what limits it and where."""
    w = target / np.maximum(ps, 1e-12)  # sd at sigma 1
    z = w * np.gradient(w, grid)  # sdd at sigma 1
    with np.errstate(divide="ignore", invalid="ignore"):
        s_vel = vel / np.abs(qs * w[:, None])
        qdd1 = np.abs(qss * (w**2)[:, None] + qs * z[:, None])
        s_acc = np.sqrt(acc / qdd1)
        bounds = [(s_vel, "velocity limit of {}"), (s_acc, "acceleration limit of {}")]
        if coef is not None:
            a, b, c = coef
            dyn = a * z[:, None] + b * (w**2)[:, None]
            room = tau_max - np.where(dyn >= 0, c, -c)
            s_tau = np.sqrt(np.maximum(room, 0.0) / np.abs(dyn))
            bounds.append((s_tau, "torque limit of {}"))
    best, what, where = 1.0, "", float(grid[0])
    for arr, label in bounds:
        arr = np.where(np.isfinite(arr), arr, np.inf)
        i, j = np.unravel_index(int(np.argmin(arr)), arr.shape)
        if arr[i, j] < best:
            best, what, where = float(arr[i, j]), label.format(names[j]), float(grid[i])
    return best, what, where


def _paint_data(model, run: _StrokeRun, opt: TimingOptions, dyn, margins) -> _PaintData:
    """Evaluate the painted part of ``run`` on its grid (the cached part of a stroke)."""
    a, b = float(run.ss[run.e0]), float(run.ss[run.e1])
    full = _grid(run.ss, opt.grid_per_knot)
    grid = _sub_grid(full, a, b) if b > a else np.array([a, a])
    if b <= a:  # one valve-on pose: nothing to fly
        grid = np.array([a, a + 1e-9])
    q, qs, qss = run.path(grid), run.path(grid, 1), run.path(grid, 2)
    _, v = model.tcp_motion(q, qs)
    ps = np.linalg.norm(v, axis=1)
    coef = dyn.coefficients(q, qs, qss) if dyn is not None else None
    target = np.interp(grid, run.ss, run.v)
    spans, j, on = [], 0, run.on
    while j < len(on):
        if on[j]:
            k = j
            while k + 1 < len(on) and on[k + 1]:
                k += 1
            spans.append((float(run.ss[j]), float(run.ss[k])))
            j = k + 1
        else:
            j += 1
    kv, ka, kt = margins
    tau_max = dyn.limits * kt if dyn is not None else None
    sigma, limiting, where = _stroke_sigma(
        model, grid, ps, qs, qss, coef, target, model.velocity_limits * kv,
        model.acceleration_limits * ka, tau_max, model.joint_names,
    )  # fmt: skip
    return _PaintData(grid, ps, qs, qss, coef, target, spans, sigma, limiting, where)


class TimingCache:
    """The painted part of each stroke, evaluated once for every tour order of a plan (and
    mirrored for a stroke flown backwards): keyed by the stroke's joint solution."""

    def __init__(self):
        self._paint: dict[bytes, tuple[_PaintData, float]] = {}
        self._dynamics: dict[int, PathDynamics | None] = {}
        self.hits = 0

    def dynamics(self, model: RobotModel, opt: TimingOptions) -> PathDynamics | None:
        """The model's :class:`PathDynamics` (None without torque limits)."""
        if not opt.torque_limits:
            return None
        if id(model) not in self._dynamics:
            dyn = PathDynamics(model)
            self._dynamics[id(model)] = dyn if dyn.active else None
        return self._dynamics[id(model)]

    @staticmethod
    def _key(run: _StrokeRun, opt: TimingOptions, reverse: bool) -> bytes:
        q, v, on = run.q, run.v, run.on
        if reverse:
            q, v, on = q[::-1], v[::-1], on[::-1]
        parts = (q.tobytes(), v.tobytes(), on.tobytes(), repr(opt.model_dump()).encode())
        return b"|".join(parts)

    def paint(self, model, run: _StrokeRun, opt: TimingOptions, dyn, margins) -> _PaintData:
        key = self._key(run, opt, False) + repr(margins).encode()
        if key in self._paint:
            self.hits += 1
            return self._paint[key][0]
        rkey = self._key(run, opt, True) + repr(margins).encode()
        if rkey in self._paint:
            self.hits += 1
            data, L = self._paint[rkey]
            return data.mirrored(L)
        data = _paint_data(model, run, opt, dyn, margins)
        self._paint[key] = (data, float(run.ss[-1]))
        return data


def stroke_speed_limit(
    model: RobotModel, q: np.ndarray, stroke, options=None, cache: TimingCache | None = None
) -> tuple[float, str, float]:
    """(sigma, limiting, arc position m) of one stroke solution ``q`` (poses in the stroke's
    order): the largest uniform fraction of its target speed the joints can hold over its
    painted part (1 if they hold it), what sets it and where (from the first paint edge).
    ``cache``: the plan's :class:`TimingCache`, so that timing reuses what is computed."""
    opt = options or TimingOptions()
    cache = cache if cache is not None else TimingCache()
    pts, _ = model.tcp_points_axes(q)
    run = _make_run(0, np.arange(len(q)), pts, q, stroke.valve_on, stroke.speed_m_s)
    if run is None or not run.painted:
        return 1.0, "", 0.0
    margins = (opt.limit_margin, opt.limit_margin, opt.torque_margin)
    data = cache.paint(model, run, opt, cache.dynamics(model, opt), margins)
    return data.sigma, data.limiting, data.worst_s - float(run.ss[run.e0])


def _make_run(stroke, poses, pts, q, on, v) -> _StrokeRun | None:
    d = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    keep = np.concatenate([[True], d > 1e-7])
    poses, on, v = np.asarray(poses)[keep], np.asarray(on, bool)[keep], np.asarray(v, float)[keep]
    if len(poses) < 2:
        return None
    ss = np.concatenate([[0.0], np.cumsum(d[keep[1:]])])
    if not np.all(np.isfinite(v) & (v > 0)):
        raise PlanningError(f"stroke {stroke}: speed_m_s must be > 0 on every pose")
    return _StrokeRun(stroke, poses, ss, _Path(ss, q[keep]), on, v, q=q[keep])


# ---------------------------------------------------------------- TOPP-RA on a piece
def _coef_at(piece: _Piece, s: np.ndarray):
    """Torque coefficients at path positions ``s`` (linear between gridpoints)."""
    g = piece.grid

    def lerp(arr):
        return np.column_stack([np.interp(s, g, arr[:, j]) for j in range(arr.shape[1])])

    return tuple(lerp(x) for x in piece.coef)


def _prepare(piece: _Piece, model, dyn) -> None:
    """|dp/ds| and the torque coefficients at the piece's gridpoints."""
    q, qs, qss = piece.path(piece.grid), piece.path(piece.grid, 1), piece.path(piece.grid, 2)
    _, v = model.tcp_motion(q, qs)
    piece.ps = np.linalg.norm(v, axis=1)
    if dyn is not None:
        piece.coef = dyn.coefficients(q, qs, qss)


def _instance(piece: _Piece, model, dyn, kv: float, ka: float, kt: float, hold=False):
    """toppra's TOPPRA on the piece: joint velocity, acceleration and torque limits (scaled
    by kv, ka, kt) and the TCP speed cap."""
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    if piece.ps is None:
        _prepare(piece, model, dyn)
    cons = [
        constraint.JointVelocityConstraint(model.velocity_limits * kv),
        constraint.JointAccelerationConstraint(model.acceleration_limits * ka),
    ]
    if piece.coef is not None and dyn is not None:
        cons.append(_torque_constraint(piece.coef, dyn.limits * kt))
    if piece.cap is not None and np.any(np.isfinite(piece.cap)):
        ps = np.maximum(piece.ps, 1e-9)
        xmax = np.where(np.isfinite(piece.cap), (piece.cap / ps) ** 2, 1e12)
        xmin = None
        if hold and piece.hold is not None:  # the edge speed held near the paint edges
            xmin = np.where(piece.hold, xmax * (1 - 1e-6), 0.0)
        cons.append(_speed_cap(xmax, xmin))
    return algo.TOPPRA(cons, piece.path, gridpoints=piece.grid, solver_wrapper="seidel")


def _limit_ratios(piece: _Piece, model, dyn, dt: float):
    """Max |qd|/vel, |qdd|/acc and |tau|/limit over a dense sampling of the timed piece."""
    n = max(50, int(math.ceil(piece.duration / (dt / 4))))
    rv = ra = rt = 0.0
    vel, acc = model.velocity_limits, model.acceleration_limits
    for t in _dense_times(piece.duration, n):
        s, sd, u = piece.law.at(t)
        qs, qss = piece.path(s, 1), piece.path(s, 2)
        qd = np.abs(qs * sd[:, None])
        qdd = qss * (sd**2)[:, None] + qs * u[:, None]
        rv, ra = max(rv, float(np.max(qd / vel))), max(ra, float(np.max(np.abs(qdd) / acc)))
        if piece.coef is not None and dyn is not None:
            a, b, c = _coef_at(piece, s)
            tau = a * u[:, None] + b * (sd**2)[:, None] + c
            rt = max(rt, float(np.max(np.abs(tau) / dyn.limits)))
    return rv, ra, rt


def _dense_times(duration: float, n: int):
    """``np.linspace(0, duration, n)`` in blocks of at most ``_CHUNK`` samples."""
    if n <= _CHUNK:
        yield np.linspace(0.0, duration, n)
        return
    for a in range(0, n, _CHUNK):
        yield np.minimum(duration * np.arange(a, min(n, a + _CHUNK)) / (n - 1), duration)


def _check_duration(piece: _Piece, dt: float) -> None:
    """Refuse a piece too long to sample at the control period (before sampling it)."""
    n = piece.duration / dt
    if n > MAX_SAMPLES:
        where = f"stroke {piece.stroke}" if piece.kind is SegmentKind.STROKE else "an air move"
        raise PlanningError(
            f"{where} (poses {piece.pose_start}-{piece.pose_stop}) takes {piece.duration:.4g} "
            f"s: {n:.3g} samples at the {1e3 * dt:g} ms control period exceed the limit of "
            f"{MAX_SAMPLES:,} (stack.motion.timing.MAX_SAMPLES); check the gun speed, the "
            "robot's joint limits and planner.timing.control_period_s (in s)"
        )


def _time_piece(piece: _Piece, model, dyn, opt: TimingOptions) -> bool:
    """TOPP-RA on a transition / air / lead piece between its end speeds, then the jerk
    filter; the limits are tightened until a dense sampling keeps the true ones (TOPP-RA
    holds them at gridpoints only). False if there is no timing between those speeds."""
    dt = float(opt.control_period_s)
    kv = ka = opt.limit_margin
    kt = opt.torque_margin
    ok_vel = (opt.limit_margin + 1.0) / 2 + 0.005
    ok_tau = (opt.torque_margin + 1.0) / 2
    hold = opt.jerk_time_s > 0 and piece.hold is not None
    for _ in range(5):
        inst = _instance(piece, model, dyn, kv, ka, kt, hold)
        _, sd, _ = inst.compute_parameterization(piece.sd0, piece.sd1)
        if (sd is None or np.any(~np.isfinite(sd))) and hold:
            hold = False  # no room to hold the edge speed: time it without, unfiltered there
            inst = _instance(piece, model, dyn, kv, ka, kt)
            _, sd, _ = inst.compute_parameterization(piece.sd0, piece.sd1)
        if sd is None or np.any(~np.isfinite(sd)):
            return False
        sd = np.maximum(sd, 0.0)
        sd[0], sd[-1] = piece.sd0, piece.sd1
        law = _GridLaw(piece.grid, sd)
        piece.law = law
        if opt.jerk_time_s > 0 and law.duration > 0:
            filtered = _jerk_filtered(law, opt.jerk_time_s, dt / 8, piece.sd0 > 0, piece.sd1 > 0)
            piece.law = filtered if filtered is not None else law
        _check_duration(piece, dt)
        rv, ra, rt = _limit_ratios(piece, model, dyn, dt)
        if rv <= ok_vel and ra <= ok_vel and rt <= ok_tau:
            return True
        kv *= min(1.0, opt.limit_margin / rv)
        ka *= min(1.0, opt.limit_margin / ra)
        kt *= min(1.0, opt.torque_margin / max(rt, 1e-9))
    return True


def _max_start_speed(piece: _Piece, model, dyn, opt: TimingOptions) -> float:
    """Largest start speed from which the piece can still end at its end speed."""
    inst = _instance(piece, model, dyn, opt.limit_margin, opt.limit_margin, opt.torque_margin)
    K = inst.compute_controllable_sets(piece.sd1, piece.sd1)
    return float(math.sqrt(max(0.0, K[0, 1]))) if np.all(np.isfinite(K[0])) else 0.0


def _max_end_speed(piece: _Piece, model, dyn, opt: TimingOptions) -> float:
    """Largest end speed the piece can reach from its start speed."""
    inst = _instance(piece, model, dyn, opt.limit_margin, opt.limit_margin, opt.torque_margin)
    L = inst.compute_reachable_sets(piece.sd0, piece.sd0)
    return float(math.sqrt(max(0.0, L[-1, 1]))) if np.all(np.isfinite(L[-1])) else 0.0


# ---------------------------------------------------------------- the program's pieces
def _increments(poses: np.ndarray, pts_of: dict, q: np.ndarray, sid: np.ndarray) -> np.ndarray:
    """Spline parameter steps between consecutive poses: the TCP chord (so that |dp/ds| stays
    near 1, as on the strokes the transitions join), the joint motion where the TCP hardly
    moves (the arm turning the gun on the spot)."""
    p = np.array([pts_of[int(i)] for i in poses])
    same = (sid[poses[1:]] == sid[poses[:-1]]) & (sid[poses[1:]] >= 0)
    d = np.linalg.norm(np.diff(p, axis=0), axis=1)
    dq = np.linalg.norm(np.diff(q[poses], axis=0), axis=1)
    return np.where(same, d, np.maximum(d, _AIR_RAD_M * dq))


def _knot_path(poses, pts_of: dict, q, sid, bc0=None, bc1=None, model=None, curvature=None):
    """A spline through ``poses`` (program order) over :func:`_increments`; ``bc0`` /
    ``bc1``: end tangents (the strokes' own at their paint edges); with ``model``, fitted
    again over the TCP arc length of its spans (sparse via points: the chord is shorter than
    the curve, and |dp/ds| would jump from 1 at a clamped end). (path, knot parameters, knot
    poses) or None if fewer than two distinct poses."""
    poses = np.asarray(poses, int)
    idx = np.nonzero(np.concatenate([[True], _increments(poses, pts_of, q, sid) > 1e-9]))[0]
    idx[-1] = len(poses) - 1  # a repeated end pose stands for its twin
    poses = poses[idx]
    if len(poses) < 2:
        return None
    ss = np.concatenate([[0.0], np.cumsum(_increments(poses, pts_of, q, sid))])
    ends = [("not-a-knot" if bc is None else bc) for bc in (bc0, bc1)]
    if len(poses) < 4:
        ends = [("natural" if e == "not-a-knot" else e) for e in ends]
    bc = "not-a-knot" if ends == ["not-a-knot", "not-a-knot"] else tuple(ends)
    path = _Path(ss, q[poses], bc, curvature)
    if model is not None:  # once more over the TCP arc length of each span: |dp/ds| ~ 1
        f = np.linspace(0.0, 1.0, 9)
        inner = (ss[:-1, None] + f[None, :] * np.diff(ss)[:, None]).ravel()
        tcp = model.tcp_points_axes(path(inner))[0].reshape(len(ss) - 1, len(f), 3)
        arc = np.linalg.norm(np.diff(tcp, axis=1), axis=2).sum(axis=1)
        d = np.maximum(arc, np.diff(ss))  # no shorter than the joint-motion floor
        ss = np.concatenate([[0.0], np.cumsum(d)])
        path = _Path(ss, q[poses], bc, curvature)
    return path, ss, poses


def _classify(gun: GunPath, a: int, b: int) -> str:
    """Kind of the transition from stroke ``a`` to stroke ``b`` (-1: program start / end)."""
    if a < 0 or b < 0:
        return TransitionKind.HOME.value
    same = int(gun.strokes[a].patch) == int(gun.strokes[b].patch) if gun.strokes else True
    return (TransitionKind.TURNAROUND if same else TransitionKind.BETWEEN_PATCHES).value


class _Program:
    """The kept poses cut into stroke runs (one spline each over the TCP arc length)."""

    def __init__(self, model, gun: GunPath, jp: JointPath, keep: np.ndarray):
        self.model, self.gun, self.q = model, gun, jp.q
        self.sid = np.asarray(gun.stroke_id, dtype=int)
        kept = np.nonzero(keep)[0]
        if len(kept) < 2:
            raise PlanningError("fewer than two usable poses: nothing to time")
        self.kept = kept
        pts, _ = model.tcp_points_axes(jp.q[kept])
        self.pts = {int(k): pts[j] for j, k in enumerate(kept)}
        ks = self.sid[kept]
        on, v = np.asarray(gun.valve_on, bool), np.asarray(gun.speed_m_s, float)
        self.runs: list[_StrokeRun] = []
        start = 0
        for i in range(1, len(kept) + 1):
            if i == len(kept) or ks[i] != ks[start]:
                idx = kept[start:i]
                if ks[start] >= 0:
                    run = _make_run(int(ks[start]), idx, pts[start:i], jp.q[idx], on[idx], v[idx])
                    if run is not None:
                        self.runs.append(run)
                start = i
        self.painted = [r for r in self.runs if r.painted]

    def between(self, a: int | None, b: int | None) -> np.ndarray:
        """Kept poses from pose ``a`` to pose ``b`` inclusive (None: program start / end)."""
        k = self.kept
        lo = 0 if a is None else int(np.searchsorted(k, a))
        hi = len(k) if b is None else int(np.searchsorted(k, b)) + 1
        return k[lo:hi]


def _edge_speed(run: _StrokeRun, at_end: bool) -> float:
    """Path speed at a stroke's paint edge: its stroke piece's first / last value."""
    sd = run.scale * run.paint.target / np.maximum(run.paint.ps, 1e-12)
    return float(sd[-1] if at_end else sd[0])


def _stroke_piece(run: _StrokeRun) -> _Piece:
    """The painted part of a stroke at its scaled target speed."""
    data = run.paint
    a, b = float(data.grid[0]), float(data.grid[-1])
    p = _Piece(
        SegmentKind.STROKE, run.stroke, _SubPath(run.path, a, b), run.ss[run.e0 : run.e1 + 1],
        run.poses[run.e0 : run.e1 + 1], data.grid,
    )  # fmt: skip
    p.ps, p.coef, p.target, p.scale = data.ps, data.coef, data.target, run.scale
    p.paint_spans = list(data.spans)
    sd = run.scale * data.target / np.maximum(data.ps, 1e-12)
    p.sd0, p.sd1 = float(sd[0]), float(sd[-1])
    p.law = _GridLaw(data.grid, sd)
    return p


def _blended(prog: _Program, opt: TimingOptions, prev, nxt, kind: str, every=False):
    """One transition from the paint edge of ``prev`` (a run, or None: program start) to
    that of ``nxt``: one C1 spline through the via points (``every``: through every lead and
    air-move pose), the air TCP cap, the edge speed held near each edge."""
    a = prev.poses[prev.e1] if prev is not None else None
    b = nxt.poses[nxt.e0] if nxt is not None else None
    bc0 = (1, prev.path(np.array([prev.ss[prev.e1]]), 1)[0]) if prev is not None else None
    bc1 = (1, nxt.path(np.array([nxt.ss[nxt.e0]]), 1)[0]) if nxt is not None else None
    poses = prog.between(a, b)
    if not every:
        poses = _via_points(prog, poses, prev, nxt)
    bend = {}  # meet the strokes' curvature at the edges: no acceleration step there
    if prev is not None:
        bend[0] = prev.path(np.array([prev.ss[prev.e1]]), 2)[0]
    if nxt is not None:
        bend[1] = nxt.path(np.array([nxt.ss[nxt.e0]]), 2)[0]
    made = _knot_path(poses, prog.pts, prog.q, prog.sid, bc0, bc1, prog.model, bend)
    if made is None:
        return None
    path, ss, kp = made
    piece = _Piece(SegmentKind.TRANSITION, -1, path, ss, kp, _grid(ss, 3 * opt.grid_per_knot))
    piece.transition = kind
    cap = np.full(len(piece.grid), opt.air_tcp_speed_m_s or math.inf)
    hold = 0.75 * opt.jerk_time_s  # half a filter window at the edge speed, with a margin
    held = np.zeros(len(piece.grid), bool)
    if prev is not None:
        v0 = float(prev.v[prev.e1] * prev.scale)
        near = piece.grid <= hold * v0 + 1e-9
        cap[near], held[near] = v0, True
        piece.sd0 = _edge_speed(prev, True)
    if nxt is not None:
        v1 = float(nxt.v[nxt.e0] * nxt.scale)
        near = piece.grid >= ss[-1] - hold * v1 - 1e-9
        cap[near], held[near] = v1, True
        piece.sd1 = _edge_speed(nxt, False)
    piece.cap, piece.hold = cap, held if held.any() else None
    return piece


#: a direction change above this between air-move samples makes a via point (a corner of
#: the retract / transit / approach polyline)
_CORNER_DEG = 20.0
#: longest spline span on a straight air-move leg (more via points keep the spline on it)
_LEG_M = 0.25


def _via_points(prog: _Program, poses: np.ndarray, prev, nxt) -> np.ndarray:
    """The knots of a blended transition: its two ends (paint edges or rest), the air move's
    corners but its first and last (the retract and approach corners, which the gun flies
    by, as a controller's zone would), its middle when no corner is left (the top of a
    turnaround, at the retract height) and points every :data:`_LEG_M` on long legs. Left
    out are the lead-out / lead-in samples, through which the spline would have to turn
    on the spot (slow) or dip towards the part."""
    own = {r.stroke for r in (prev, nxt) if r is not None}
    inner = np.array([i for i in poses[1:-1] if prog.sid[i] < 0 or prog.sid[i] not in own], int)
    if not len(inner):
        return np.array([poses[0], poses[-1]])
    pts = np.array([prog.pts[int(i)] for i in poses])
    where = {int(k): j for j, k in enumerate(poses)}
    cos_corner = math.cos(math.radians(_CORNER_DEG))
    corners = []
    for i in inner:
        j = where[int(i)]
        d0, d1 = pts[j] - pts[j - 1], pts[j + 1] - pts[j]
        n0, n1 = np.linalg.norm(d0), np.linalg.norm(d1)
        if n0 > 0 and n1 > 0 and (d0 @ d1) / (n0 * n1) < cos_corner:
            corners.append(int(i))
    keep_corners = set(corners[1:-1])
    if not keep_corners:  # the middle of the air move by arc length
        p = np.array([prog.pts[int(i)] for i in inner])
        d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        keep_corners = {int(inner[int(np.argmin(np.abs(d - d[-1] / 2)))])}
    keep, last = [poses[0]], pts[0]
    for i in inner:
        j = where[int(i)]
        if int(i) in keep_corners or np.linalg.norm(pts[j] - last) >= _LEG_M:
            keep.append(i)
            last = pts[j]
    keep.append(poses[-1])
    return np.asarray(keep, int)


def _lead(run: _StrokeRun, opt: TimingOptions, out: bool, kind: str) -> _Piece | None:
    """A stroke's lead-out (paint edge to rest at its end) or lead-in (rest at its start to
    the paint edge), capped at the stroke speed."""
    if (out and run.e1 == len(run.poses) - 1) or (not out and run.e0 == 0):
        return None
    i = run.e1 if out else run.e0
    sl = slice(i, None) if out else slice(0, i + 1)
    s0, s1 = (float(run.ss[i]), float(run.ss[-1])) if out else (0.0, float(run.ss[i]))
    grid = _sub_grid(_grid(run.ss, opt.grid_per_knot), s0, s1)
    p = _Piece(SegmentKind.STROKE, run.stroke, _SubPath(run.path, s0, s1), run.ss[sl],
               run.poses[sl], grid)  # fmt: skip
    p.cap = np.interp(grid, run.ss, run.v) * run.scale
    p.transition = kind
    if out:
        p.sd0 = _edge_speed(run, True)
    else:
        p.sd1 = _edge_speed(run, False)
    return p


def _rest_to_rest(prog: _Program, opt: TimingOptions, prev, nxt, kind: str) -> list[_Piece]:
    """Lead-out to rest, air move from rest to rest, lead-in from rest."""
    out = []
    if prev is not None and (p := _lead(prev, opt, True, kind)) is not None:
        out.append(p)
    a = prev.poses[-1] if prev is not None else None
    b = nxt.poses[0] if nxt is not None else None
    made = _knot_path(prog.between(a, b), prog.pts, prog.q, prog.sid)
    if made is not None:
        path, ss, kp = made
        p = _Piece(SegmentKind.AIR, -1, path, ss, kp, _grid(ss, opt.grid_per_knot))
        p.cap = np.full(len(p.grid), opt.air_tcp_speed_m_s or math.inf)
        p.transition = kind
        out.append(p)
    if nxt is not None and (p := _lead(nxt, opt, False, kind)) is not None:
        out.append(p)
    return out


def _lower(run: _StrokeRun, want: float, can: float, opt: TimingOptions, what: str) -> None:
    """Slow ``run`` so that its lead-in / lead-out reaches (leaves) its edge speed."""
    ratio = min(can / want, 0.98) if want > 0 else 0.98
    run.scale = max(run.scale * ratio * opt.speed_margin, 1e-3)
    run.limit = f"joint acceleration limits: {what} too short for the gun speed"


def _inside_position_limits(piece: _Piece, model) -> bool:
    """Whether a blend's spline stays inside the joints' ranges: its knots are IK poses
    (inside by the IK's margin), but between sparse via points it can swing past a limit;
    such a blend is not flown (the next choice is tried)."""
    q = piece.path(piece.grid)
    return bool(np.all(q >= model.position_lower) and np.all(q <= model.position_upper))


def _join(prog, gun, opt, prev, nxt, model, dyn, follow=False) -> tuple[list[_Piece], bool]:
    """The pieces from ``prev``'s paint edge to ``nxt``'s, blended when asked and possible
    (``follow``: along every air-move pose, not just the via points); (pieces, True) when a
    stroke had to be slowed (the layout is then made again)."""
    kind = _classify(gun, prev.stroke if prev else -1, nxt.stroke if nxt else -1)
    if opt.transitions == Transitions.BLENDED:
        # through the via points, else along the whole air move
        for every in (True,) if follow else (False, True):
            t = _blended(prog, opt, prev, nxt, kind, every)
            if (
                t is not None
                and _inside_position_limits(t, model)
                and _time_piece(t, model, dyn, opt)
            ):
                return [t], False
    group = _rest_to_rest(prog, opt, prev, nxt, kind)
    for p in group:
        if _time_piece(p, model, dyn, opt):
            continue
        if p.kind is SegmentKind.STROKE and p.sd0 > 0:
            _lower(prev, p.sd0, _max_start_speed(p, model, dyn, opt), opt, "lead-out")
            return group, True
        if p.kind is SegmentKind.STROKE and p.sd1 > 0:
            _lower(nxt, p.sd1, _max_end_speed(p, model, dyn, opt), opt, "lead-in")
            return group, True
        raise PlanningError(
            f"TOPP-RA found no feasible timing for the air move at poses "
            f"{p.pose_start}-{p.pose_stop}"
        )
    if opt.transitions == Transitions.BLENDED:
        for p in group:
            p.blended_from = 0  # a blend that failed, flown rest to rest
    return group, False


def _layout(prog: _Program, gun: GunPath, opt: TimingOptions, cache, dyn, follow=()):
    """The program's pieces in order, every stroke's speed scale settled; the joins in
    ``follow`` fly along their whole air move."""
    model = prog.model
    margins = (opt.limit_margin, opt.limit_margin, opt.torque_margin)
    for run in prog.painted:
        run.paint = cache.paint(model, run, opt, dyn, margins)
        if run.paint.sigma < 1.0:
            run.scale, run.limit = run.paint.sigma * opt.speed_margin, run.paint.limiting
    bounds = [None, *prog.painted, None]
    for _ in range(8):
        pieces: list[_Piece] = []
        again = False
        for i in range(len(bounds) - 1):
            if i > 0:
                pieces.append(_stroke_piece(bounds[i]))
            group, slowed = _join(prog, gun, opt, bounds[i], bounds[i + 1], model, dyn, i in follow)
            for p in group:
                p.join = i
            pieces.extend(group)
            again |= slowed
        if not again:
            return pieces
    raise PlanningError(
        "timing: the strokes' lead-ins / lead-outs cannot reach their gun speeds; lengthen "
        "raster.lead_mm"
    )


def _speed_issues(prog: _Program, gun: GunPath, opt: TimingOptions) -> list[SpeedIssue]:
    """One issue per stroke flown slower than its target speed."""
    patches = {i: int(st.patch) for i, st in enumerate(gun.strokes)}
    out = []
    for run in prog.painted:
        if run.scale >= 1.0:
            continue
        data = run.paint
        want = float(np.max(data.target))
        allowed = min(1.0, run.scale / opt.speed_margin)
        issue = SpeedIssue(
            stroke=run.stroke,
            patch=patches.get(run.stroke, -1),
            arc_position_m=max(0.0, data.worst_s - float(data.grid[0])),
            target_speed_m_s=want,
            achieved_speed_m_s=want * allowed,
            shortfall_fraction=1.0 - allowed,
            reachable_speed_m_s=want * run.scale,
            limiting=run.limit or data.limiting,
            retimed=opt.on_unreachable_speed is UnreachableSpeed.REDUCE,
        )
        if opt.on_unreachable_speed is UnreachableSpeed.RAISE:
            raise PlanningError(
                f"{issue.message()} (on_unreachable_speed is 'raise'; 'reduce' re-times the "
                "stroke at the reachable speed)"
            )
        out.append(issue)
    return out


def _check_gravity(model, gun: GunPath, q: np.ndarray, poses: np.ndarray, dyn, opt) -> None:
    """Refuse a plan whose arm cannot even hold itself still at a planned pose."""
    if dyn is None:
        return
    g = np.abs(dyn.gravity(q))
    over = g > dyn.limits * opt.torque_margin
    if not over.any():
        return
    k, j = (int(x) for x in np.argwhere(over)[0])
    pose = int(poses[k])
    sid = int(np.asarray(gun.stroke_id)[pose])
    where = f"stroke {sid}" if sid >= 0 else "an air move"
    p = 1e3 * np.asarray(gun.points[pose], float)
    raise PlanningError(
        f"{model.joint_names[j]}: gravity alone needs {g[k, j]:.0f} N·m at pose {pose} "
        f"({where}, TCP at [{p[0]:.0f}, {p[1]:.0f}, {p[2]:.0f}] mm), over its effort limit "
        f"{dyn.limits[j]:.0f} N·m x planner.timing.torque_margin {opt.torque_margin:g}: the "
        "arm cannot hold the gun there; move the robot (robot.base_pose) or check the URDF's "
        "masses and effort limits"
    )


def _kept_poses(gun: GunPath, joint_path: JointPath, opt: TimingOptions):
    """Poses to time (IK solved) and the skipped ones (only with ``allow_failed_poses``)."""
    n_poses = len(gun.points)
    if joint_path.q.shape[0] != n_poses:
        raise PlanningError("joint path and gun path have different numbers of poses")
    keep = np.asarray(joint_path.success, bool).copy()
    skipped = tuple(int(i) for i in np.nonzero(~keep)[0])
    if skipped and not opt.allow_failed_poses:
        raise PlanningError(
            f"{len(skipped)} of {n_poses} poses have no IK solution (first: pose {skipped[0]}); "
            f"{joint_path.report.summary()}"
        )
    return keep, skipped


# ---------------------------------------------------------------- sampling and checks
def resolve_valve_delays(gun, opt: TimingOptions) -> ValveDelays:
    """The valve delays a plan is made for (``planner.timing`` overrides, else the gun
    spec); the trajectory file carries the result."""
    return ValveDelays.resolve(gun, opt.valve_open_delay_s, opt.valve_close_delay_s)


def _start_dwell(pieces, open_delay_s: float, dt: float) -> float:
    """Rest (a whole number of periods) before the first piece so that the first valve
    opens at the second sample at the earliest."""
    t = 0.0
    for p in pieces:
        if p.paint_spans:
            open_t = t + p.law.t_at(p.paint_spans[0][0]) - open_delay_s
            return float(max(0, math.ceil((dt - open_t) / dt - 1e-9)) * dt)
        t += p.duration
    return 0.0


@dataclass
class _Samples:
    """The program sampled at the control period (sample k at k * period)."""

    times: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    stroke_id: np.ndarray
    painted: np.ndarray
    which: np.ndarray  # piece of each sample
    total: float  # program duration (s)
    tcp: np.ndarray
    speed: np.ndarray
    target: np.ndarray  # stroke target speed on painted samples (unscaled), nan elsewhere
    commanded: np.ndarray  # commanded speed on painted samples, nan elsewhere
    tau: np.ndarray | None
    axes: np.ndarray  # spray direction at the samples


def _sample(
    pieces, model: RobotModel, opt: TimingOptions, delays: ValveDelays, dyn, sid
) -> _Samples:
    """Lay the pieces end to end on one time axis and sample them every period."""
    dt = float(opt.control_period_s)
    # A program whose first valve would open before the first control sample (short
    # lead-in, valve delay) starts with a dwell at the first pose: a trajectory always
    # begins with the valve shut.
    t = _start_dwell(pieces, delays.open_s, dt)
    for p in pieces:
        p.t0 = t
        t += p.duration
    total = t
    if total / dt > MAX_SAMPLES:
        raise PlanningError(
            f"the timed program takes {total:.4g} s: {total / dt:.3g} samples at the "
            f"{1e3 * dt:g} ms control period exceed the limit of {MAX_SAMPLES:,} "
            "(stack.motion.timing.MAX_SAMPLES); check the gun speed, the robot's joint limits and "
            "planner.timing.control_period_s (in s)"
        )
    times = np.arange(int(math.floor(total / dt + 1e-9)) + 1) * dt
    if times[-1] < total - 1e-12:
        times = np.append(times, times[-1] + dt)  # one more sample, at rest at the end
    K, n = len(times), model.num_joints
    Q, QD, QDD = np.empty((K, n)), np.zeros((K, n)), np.zeros((K, n))
    TAU = np.zeros((K, n)) if dyn is not None else None
    S_ID = np.full(K, -1, dtype=int)
    PAINT = np.zeros(K, dtype=bool)
    VT, VC = np.full(K, np.nan), np.full(K, np.nan)
    starts = np.array([p.t0 for p in pieces])
    which = np.clip(np.searchsorted(starts, times, side="right") - 1, 0, len(pieces) - 1)
    for k, p in enumerate(pieces):
        m = np.nonzero(which == k)[0]
        if not len(m):
            continue
        s, sd, u = p.law.at(np.clip(times[m] - p.t0, 0.0, p.duration))
        qs, qss = p.path(s, 1), p.path(s, 2)
        Q[m] = p.path(s)
        QD[m] = qs * sd[:, None]
        QDD[m] = qss * (sd**2)[:, None] + qs * u[:, None]
        if TAU is not None:
            if p.coef is None:
                _prepare(p, model, dyn)
            a, b, c = _coef_at(p, s)
            TAU[m] = a * u[:, None] + b * (sd**2)[:, None] + c
        if p.kind is SegmentKind.TRANSITION:  # lead-out, air move, lead-in: by nearest pose
            S_ID[m] = sid[p.poses_at(s)]
        else:
            S_ID[m] = p.stroke
        if p.paint_spans:
            pm = np.zeros(len(s), bool)
            for a0, b0 in p.paint_spans:
                pm |= (s >= a0 - 1e-9) & (s <= b0 + 1e-9)
            PAINT[m[pm]] = True
            VT[m[pm]] = np.interp(s[pm], p.grid, p.target)
            VC[m[pm]] = VT[m[pm]] * p.scale
    end = times >= total
    last = pieces[-1]
    Q[end] = last.path(np.array([last.path.path_interval[1]]))[0]
    QD[end] = 0.0
    QDD[end] = 0.0
    if TAU is not None and end.any():
        TAU[end] = dyn.gravity(Q[end][:1])[0]
    P, AX, PD = _tcp_states(model, Q, QD)
    return _Samples(
        times, Q, QD, QDD, S_ID, PAINT, which, float(total), P, np.linalg.norm(PD, axis=1),
        VT, VC, TAU, AX,
    )  # fmt: skip


def _tcp_states(model: RobotModel, Q: np.ndarray, QD: np.ndarray):
    """TCP positions, spray axes and linear velocities (each (K, 3)) in one Drake pass."""
    from pydrake.multibody.tree import JacobianWrtVariable

    plant, ctx = model.plant, model._ctx()
    w, tcp, kq, zero, axis = (
        plant.world_frame(), model.tcp_frame, JacobianWrtVariable.kQDot, np.zeros(3),
        model.spray_axis,
    )  # fmt: skip
    P, AX, V = (np.empty((len(Q), 3)) for _ in range(3))
    for i in range(len(Q)):
        plant.SetPositions(ctx, Q[i])
        X = plant.CalcRelativeTransform(ctx, w, tcp)
        P[i] = X.translation()
        AX[i] = X.rotation().matrix() @ axis
        V[i] = plant.CalcJacobianTranslationalVelocity(ctx, kq, tcp, zero, w, w) @ QD[i]
    return P, AX, V


def _valve_schedule(pieces, times, delays: ValveDelays, warnings: list[str], opt):
    """Valve events advanced by the valve delays, and the valve command at every sample."""
    od, cd = delays.open_s, delays.close_s
    rest = opt.transitions == Transitions.REST_TO_REST
    moving_since = {}  # stroke -> when its first piece starts (rest to rest)
    for p in pieces:
        if p.stroke >= 0:
            moving_since.setdefault(p.stroke, p.t0)
    spans: list[tuple[ValveEvent, ValveEvent]] = []  # (open, close) per painted stretch
    for p in pieces:
        for a, b in p.paint_spans:
            t_on, t_off = p.t0 + p.law.t_at(a), p.t0 + p.law.t_at(b)
            open_t, close_t = t_on - od, t_off - cd
            start = moving_since.get(p.stroke, p.t0)
            if (rest or p.blended_from >= 0) and open_t < start - 1e-9:
                warnings.append(
                    f"stroke {p.stroke}: valve opens {start - open_t:.3f} s before the stroke "
                    f"starts moving (lead-in too short for the {od:.3f} s opening delay)"
                )
            if close_t <= open_t:
                warnings.append(
                    f"stroke {p.stroke}: painted part too short for the valve delays; valve "
                    "not opened"
                )
                continue
            spans.append(
                (
                    ValveEvent(max(0.0, open_t), True, p.stroke, t_on),
                    ValveEvent(close_t, False, p.stroke, t_off),
                )
            )
    spans.sort(key=lambda span: span[0].time_s)
    merged: list[tuple[ValveEvent, ValveEvent]] = []
    for opening, closing in spans:
        if merged and opening.time_s <= merged[-1][1].time_s:
            # the next stroke's opening command comes before this one's closing command:
            # closing in between would shut the valve on the next stroke, so it stays open
            first, last = merged[-1]
            where = (
                f"strokes {last.stroke} and {opening.stroke}: the valve stays open across the "
                "transition between them"
                if last.stroke != opening.stroke
                else f"stroke {opening.stroke}: the valve stays open across the gap in its paint"
            )
            gap = opening.paint_edge_time_s - last.paint_edge_time_s
            warnings.append(
                f"{where} ({gap:.3f} s from paint edge to paint edge, less than the valve's "
                f"opening delay minus its closing delay, {od - cd:.3f} s); paint flows there"
            )
            if closing.time_s > last.time_s:
                merged[-1] = (first, closing)
            continue
        merged.append((opening, closing))
    events = [e for span in merged for e in span]
    return events, valve_command(times, events)


def _verify(pieces, smp: _Samples, model, opt: TimingOptions, issues, warnings, skipped, dyn):
    """Limits, tool speed on painted samples and path lengths, checked at the period."""
    Q, QD, QDD, PAINT = smp.q, smp.qd, smp.qdd, smp.painted
    lo, hi = model.position_lower, model.position_upper
    pos_ok = bool(np.all(Q >= lo - 1e-9) and np.all(Q <= hi + 1e-9))
    vr = np.max(np.abs(QD), axis=0) / model.velocity_limits
    ar = np.max(np.abs(QDD), axis=0) / model.acceleration_limits
    limits_ok = pos_ok and bool(np.all(vr <= 1.0 + 1e-6) and np.all(ar <= 1.0 + 1e-6))
    if not pos_ok:
        j = int(np.argmax(np.max(np.maximum(Q - hi, lo - Q), axis=0)))
        warnings.append(f"joint position limit exceeded on {model.joint_names[j]}")
    torque, gravity = (), ()
    if smp.tau is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            tr = np.where(np.isfinite(dyn.limits), np.max(np.abs(smp.tau), axis=0) / dyn.limits, 0)
            g = np.abs(dyn.gravity(Q[:: max(1, len(Q) // 2000)]))
            gr = np.where(np.isfinite(dyn.limits), np.max(g, axis=0) / dyn.limits, 0)
        torque, gravity = tuple(float(x) for x in tr), tuple(float(x) for x in gr)
        if np.any(tr > 1.0 + 1e-6):
            j = int(np.argmax(tr))
            limits_ok = False
            warnings.append(
                f"planned torque reaches {100 * tr[j]:.0f} % of {model.joint_names[j]}'s "
                "effort limit"
            )
    speed = smp.speed[PAINT]
    frac = float(np.mean(np.abs(speed / smp.target[PAINT] - 1.0) <= opt.speed_tolerance))
    frac_cmd = float(np.mean(np.abs(speed / smp.commanded[PAINT] - 1.0) <= opt.speed_tolerance))
    if not PAINT.any():
        frac = frac_cmd = 1.0
    S_ID = smp.stroke_id
    step = np.linalg.norm(np.diff(smp.tcp, axis=0), axis=1)
    in_stroke = (S_ID[1:] >= 0) & (S_ID[:-1] >= 0) & (S_ID[1:] == S_ID[:-1])
    lengths = {"spray": float(step[in_stroke].sum()), "transition": float(step[~in_stroke].sum())}
    spray_time = 0.0
    for p in pieces:
        for a, b in p.paint_spans:
            spray_time += p.law.t_at(b) - p.law.t_at(a)
    dt = float(opt.control_period_s)
    jerk = np.max(np.abs(np.diff(QDD, axis=0)), axis=0) / dt if len(QDD) > 1 else np.zeros(0)
    report = TimingReport(
        cycle_time_s=float(smp.total),
        spray_time_s=float(spray_time),
        path_length_m=lengths,
        samples=len(smp.times),
        painted_samples=int(PAINT.sum()),
        tool_speed_within_tol_fraction=frac,
        speed_tolerance=opt.speed_tolerance,
        joint_limits_ok=limits_ok,
        position_ok=pos_ok,
        max_velocity_ratio=tuple(float(x) for x in vr),
        max_acceleration_ratio=tuple(float(x) for x in ar),
        speed_issues=tuple(issues),
        warnings=tuple(warnings),
        skipped_poses=skipped,
        seconds=0.0,
        peak_torque_fraction=torque,
        gravity_torque_fraction=gravity,
        max_jerk_rad_s3=tuple(float(x) for x in jerk),
        tool_speed_within_tol_of_commanded_fraction=frac_cmd,
    )
    return report, smp.commanded


def _transition_report(pieces, gun: GunPath, opt: TimingOptions, fallbacks: int, total) -> dict:
    """Time from one stroke's last paint edge to the next one's first (lead-out, air move,
    lead-in), in total and per kind; the program's start and end count as ``home``."""
    kinds = {k.value: {"count": 0, "time_s": 0.0} for k in TransitionKind}
    prev_end, prev_stroke = 0.0, -1
    for p in pieces:
        if not p.paint_spans:
            continue
        start = p.t0 + p.law.t_at(p.paint_spans[0][0])
        kind = kinds[_classify(gun, prev_stroke, p.stroke)]
        kind["count"] += 1
        kind["time_s"] += start - prev_end
        prev_end, prev_stroke = p.t0 + p.law.t_at(p.paint_spans[-1][1]), p.stroke
    kinds[TransitionKind.HOME.value]["count"] += 1
    kinds[TransitionKind.HOME.value]["time_s"] += total - prev_end
    return {
        "mode": Transitions(opt.transitions).value,
        "total_s": sum(k["time_s"] for k in kinds.values()),
        "count": sum(k["count"] for k in kinds.values()),
        "by_kind": kinds,
        "rest_to_rest_fallbacks": fallbacks,
        "jerk_time_s": opt.jerk_time_s,
    }


def time_joint_path(
    model: RobotModel,
    gun: GunPath,
    joint_path: JointPath,
    options: TimingOptions | None = None,
    cache: TimingCache | None = None,
    follow: frozenset[int] = frozenset(),
) -> TimedTrajectory:
    """Timing of a solved joint path, sampled and verified at the control period: pieces
    (strokes at their speed, transitions by TOPP-RA) → sample → valve schedule → verify.
    ``cache``: share the strokes' timing between calls (the tour orders of one plan).
    ``follow``: joins (see ``TimedTrajectory.joins``) blended along every air-move pose
    instead of through the via points only (one that came too close to the part)."""
    return lay_out_timing(model, gun, joint_path, options, cache, follow).sample()


@dataclass
class TimingLayout:
    """A joint path cut into timed pieces, not yet sampled: its cycle time is known, so the
    tour orders of a plan are compared on it and only the one kept is sampled."""

    model: RobotModel
    gun: GunPath
    options: TimingOptions
    pieces: list
    program: object
    dynamics: PathDynamics | None
    skipped: tuple[int, ...]
    issues: list[SpeedIssue]
    delays: ValveDelays
    started: float

    @property
    def cycle_time_s(self) -> float:
        dwell = _start_dwell(self.pieces, self.delays.open_s, float(self.options.control_period_s))
        return dwell + sum(p.duration for p in self.pieces)

    def sample(self) -> TimedTrajectory:
        """Sample at the control period, schedule the valve and verify."""
        model, gun, opt, pieces, dyn = (
            self.model,
            self.gun,
            self.options,
            self.pieces,
            self.dynamics,
        )
        smp = _sample(pieces, model, opt, self.delays, dyn, self.program.sid)
        warnings: list[str] = []
        events, valve = _valve_schedule(pieces, smp.times, self.delays, warnings, opt)
        # a transition flown rest to rest costs time, not quality: counted, not warned about
        fallbacks = sum(1 for p in pieces if p.blended_from >= 0 and p.kind is SegmentKind.AIR)
        report, commanded = _verify(
            pieces, smp, model, opt, self.issues, warnings, self.skipped, dyn
        )
        report = dataclasses.replace(
            report,
            seconds=time.perf_counter() - self.started,
            transitions=_transition_report(pieces, gun, opt, fallbacks, smp.total),
        )
        return TimedTrajectory(
            joint_names=model.joint_names,
            control_period_s=float(opt.control_period_s),
            time_s=smp.times,
            q=smp.q,
            qd=smp.qd,
            qdd=smp.qdd,
            valve_open=valve,
            tcp_position_m=smp.tcp,
            tcp_speed_m_s=smp.speed,
            target_speed_m_s=commanded,
            stroke_id=smp.stroke_id,
            painted=smp.painted,
            valve_events=tuple(events),
            segments=_segment_infos(pieces),
            report=report,
            valve_delays=self.delays,
            torque_nm=smp.tau,
            tcp_axis=smp.axes,
            joins=_join_times(pieces),
        )


def lay_out_timing(
    model: RobotModel,
    gun: GunPath,
    joint_path: JointPath,
    options: TimingOptions | None = None,
    cache: TimingCache | None = None,
    follow: frozenset[int] = frozenset(),
) -> TimingLayout:
    """The pieces of :func:`time_joint_path`, timed but not sampled."""
    opt = options or TimingOptions()
    started = time.perf_counter()
    keep, skipped = _kept_poses(gun, joint_path, opt)
    cache = cache if cache is not None else TimingCache()
    dyn = cache.dynamics(model, opt)
    _check_gravity(model, gun, joint_path.q[keep], np.nonzero(keep)[0], dyn, opt)
    prog = _Program(model, gun, joint_path, keep)
    pieces = _layout(prog, gun, opt, cache, dyn, follow)
    issues = _speed_issues(prog, gun, opt)
    delays = resolve_valve_delays(model.description.gun, opt)
    return TimingLayout(model, gun, opt, pieces, prog, dyn, skipped, issues, delays, started)


def _join_times(pieces) -> tuple[tuple[float, float], ...]:
    """(start, end) time of every join: from the program start / a paint edge to the next
    paint edge / the program end."""
    spans: dict[int, list[float]] = {}
    for p in pieces:
        if p.join >= 0 and not p.paint_spans:
            span = spans.setdefault(p.join, [p.t0, p.t0 + p.duration])
            span[0], span[1] = min(span[0], p.t0), max(span[1], p.t0 + p.duration)
    n = 1 + max((p.join for p in pieces), default=-1)
    return tuple(tuple(spans.get(i, (math.nan, math.nan))) for i in range(n))


def _segment_infos(pieces) -> tuple[SegmentTiming, ...]:
    """One entry per stroke (rest to rest: its lead-in, painted part and lead-out together,
    as in earlier plans), air move and blended transition."""
    out: list[SegmentTiming] = []
    for p in pieces:
        last = out[-1] if out else None
        if (
            p.kind is SegmentKind.STROKE
            and last is not None
            and last.kind is SegmentKind.STROKE
            and last.stroke == p.stroke
        ):
            out[-1] = dataclasses.replace(
                last,
                pose_stop=p.pose_stop,
                duration_s=p.t0 + p.duration - last.t_start_s,
                speed_scale=p.scale if p.paint_spans else last.speed_scale,
                gridpoints=last.gridpoints + len(p.grid),
            )
            continue
        out.append(
            SegmentTiming(
                kind=p.kind,
                stroke=p.stroke,
                pose_start=p.pose_start,
                pose_stop=p.pose_stop,
                t_start_s=p.t0,
                duration_s=p.duration,
                speed_scale=p.scale,
                gridpoints=len(p.grid),
                transition="" if p.kind is SegmentKind.STROKE else p.transition,
            )
        )
    return tuple(out)
