"""Time a joint path with TOPP-RA: constant gun speed where paint lands, time-optimal elsewhere.

The program is split into segments that start and end at rest:

* **stroke** segments (one per stroke, lead-in + painted part + lead-out) are splined in
  joint space over the TCP arc length s of the IK solutions. A first-order bound on the
  path velocity, x = sd^2 <= (v(s) / |dp/ds|)^2, caps the TCP speed at the stroke's target
  speed v; TOPP-RA (time-optimal) then rides that cap wherever joint limits allow, so the
  gun cruises at v over the painted part and accelerates / decelerates only in the lead-in /
  lead-out.
* **air** segments (the moves between strokes) are splined over joint-space distance and
  timed time-optimally under joint limits only (plus an optional TCP speed cap).

We stop at stroke ends instead of blending: it keeps every stroke's speed profile
independent of its neighbours (so a speed problem is local and reported per stroke) at the
cost of a little cycle time per turn-around.

After timing, the result is sampled at the control period and verified: joint position,
velocity and acceleration limits, and TCP speed within ``speed_tolerance`` of v on every
painted sample. If v cannot be held somewhere, a :class:`SpeedIssue` says where (stroke,
arc position), by how much, what limits it and which constant speed is reachable; with
``on_unreachable_speed="reduce"`` the stroke is re-timed at that speed.

Units: metres, seconds, radians.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from stack.errors import PlanningError
from stack.motion.kinematics import JointPath
from stack.motion.options import TimingOptions, UnreachableSpeed
from stack.motion.robot import RobotModel
from stack.motion.trajectory import ValveDelays, ValveEvent
from stack.surface.raster import GunPath

logging.getLogger("toppra").setLevel(logging.ERROR)

#: most control-period samples a program may have (2.2 h at 4 ms): more means a typo
#: (a control period in s instead of ms, a gun speed or joint limit off by orders of magnitude)
MAX_SAMPLES = 2_000_000
_CHUNK = 100_000  # samples per block in the dense checks (bounds their memory)


class SegmentKind(StrEnum):
    STROKE = "stroke"  # the gun over a stroke (painting where the valve is open)
    AIR = "air"  # an air move between strokes


@dataclass(frozen=True)
class SpeedIssue:
    """Stroke where the target speed cannot be held on the painted part."""

    stroke: int
    patch: int
    arc_position_m: float  # worst point, measured from the start of the painted part
    target_speed_m_s: float
    achieved_speed_m_s: float  # at the worst point, when timed for the target speed
    shortfall_fraction: float  # 1 - achieved / target
    reachable_speed_m_s: float  # constant speed that can be held over the painted part
    limiting: str  # what limits it (joint velocity of a joint, or acceleration)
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
    """One rest-to-rest segment of the program."""

    kind: SegmentKind
    stroke: int  # -1 for air
    pose_start: int  # first pose index (into the gun / joint path)
    pose_stop: int  # last pose index (inclusive)
    t_start_s: float
    duration_s: float
    speed_scale: float  # commanded / target speed (1 unless re-timed)
    gridpoints: int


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
            "speed_tolerance": self.speed_tolerance,
            "joint_limits_ok": self.joint_limits_ok,
            "position_ok": self.position_ok,
            "max_velocity_ratio": list(self.max_velocity_ratio),
            "max_acceleration_ratio": list(self.max_acceleration_ratio),
            "speed_issues": [s.to_dict() for s in self.speed_issues],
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
    stroke_id: np.ndarray  # (K,) stroke of the segment the sample is in, -1 on air moves
    painted: np.ndarray  # (K,) bool: gun over the painted part of a stroke
    valve_events: tuple[ValveEvent, ...]
    segments: tuple[SegmentTiming, ...]
    report: TimingReport = field(repr=False)
    valve_delays: ValveDelays = ValveDelays()  # what the valve events were advanced by

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1]) if len(self.time_s) else 0.0


class _SpeedCap:
    """toppra first-order constraint: x = sd^2 <= cap(s)^2 at every gridpoint."""

    def __new__(cls, xmax: np.ndarray):
        from toppra.constraint import LinearConstraint

        class SpeedCap(LinearConstraint):
            def __init__(self, xmax):
                super().__init__()
                self.xmax = xmax

            def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
                if len(gridpoints) != len(self.xmax):
                    raise ValueError("speed cap built for another grid")
                xb = np.column_stack([np.zeros(len(gridpoints)), self.xmax])
                return None, None, None, None, None, None, xb

        return SpeedCap(xmax)


@dataclass
class _Seg:
    kind: SegmentKind
    stroke: int
    idx: np.ndarray  # pose indices
    ss: np.ndarray  # path parameter at the kept waypoints
    path: object = None
    grid: np.ndarray | None = None
    v_target: np.ndarray | None = None  # target TCP speed at gridpoints (stroke)
    paint_spans: list = field(default_factory=list)  # [(s0, s1)]
    sd: np.ndarray | None = None
    ts: np.ndarray | None = None
    us: np.ndarray | None = None
    traj: object = None
    scale: float = 1.0
    duration: float = 0.0
    t0: float = 0.0
    v_way: np.ndarray | None = None  # target speed at the waypoints (stroke)


def _tcp_ps_norm(model: RobotModel, path, grid: np.ndarray) -> np.ndarray:
    """|dp_tcp/ds| at the gridpoints (translational Jacobian times dq/ds)."""
    _, v = model.tcp_motion(path(grid), path(grid, 1))
    return np.linalg.norm(v, axis=1)


def _grid(ss: np.ndarray, per_knot: int, min_points: int = 100) -> np.ndarray:
    """Gridpoints: every knot plus ``per_knot - 1`` points in between (more on short paths)."""
    per_knot = max(2, int(per_knot), int(math.ceil((min_points - 1) / (len(ss) - 1))))
    parts = [np.linspace(ss[i], ss[i + 1], per_knot + 1)[:-1] for i in range(len(ss) - 1)]
    return np.concatenate(parts + [ss[-1:]])


def _const_accel(grid: np.ndarray, sd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gridpoint times and per-interval path accelerations (as toppra's ConstAccel)."""
    ds = np.diff(grid)
    us = 0.5 * (sd[1:] ** 2 - sd[:-1] ** 2) / ds
    dt = 2.0 * ds / (sd[:-1] + sd[1:])
    return np.concatenate([[0.0], np.cumsum(dt)]), us


def _s_at_t(seg: _Seg, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    i = np.clip(np.searchsorted(seg.ts, t, side="right") - 1, 0, len(seg.us) - 1)
    dt = t - seg.ts[i]
    u = seg.us[i]
    sd = seg.sd[i] + u * dt
    s = seg.grid[i] + seg.sd[i] * dt + 0.5 * u * dt * dt
    return np.minimum(s, seg.grid[-1]), np.maximum(sd, 0.0), u


def _t_at_s(seg: _Seg, s: float) -> float:
    i = int(np.clip(np.searchsorted(seg.grid, s, side="right") - 1, 0, len(seg.us) - 1))
    d = s - seg.grid[i]
    v, u = seg.sd[i], seg.us[i]
    if abs(u) < 1e-12:
        tau = d / v if v > 0 else 0.0
    else:
        tau = (-v + math.sqrt(max(0.0, v * v + 2.0 * u * d))) / u
    return float(seg.ts[i] + tau)


def _time_segment(seg: _Seg, model: RobotModel, opt: TimingOptions, vel, acc) -> None:
    import toppra as ta
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    cons = [constraint.JointVelocityConstraint(vel), constraint.JointAccelerationConstraint(acc)]
    ps = _tcp_ps_norm(model, seg.path, seg.grid)
    if seg.kind is SegmentKind.STROKE:
        cap = seg.v_target * seg.scale
    else:
        cap = np.full(len(seg.grid), opt.air_tcp_speed_m_s or math.inf)
    if np.all(np.isfinite(cap)):
        xmax = np.where(ps > 1e-9, (cap / np.maximum(ps, 1e-9)) ** 2, 1e12)
        cons.append(_SpeedCap(xmax))
    inst = algo.TOPPRA(
        cons,
        seg.path,
        gridpoints=seg.grid,
        solver_wrapper="seidel",
        parametrizer="ParametrizeConstAccel",
    )
    _, sd, _ = inst.compute_parameterization(0.0, 0.0)
    if sd is None or np.any(~np.isfinite(sd)):
        where = f"stroke {seg.stroke}" if seg.kind is SegmentKind.STROKE else "air move"
        raise PlanningError(
            f"TOPP-RA found no feasible timing for the {where} at poses "
            f"{int(seg.idx[0])}-{int(seg.idx[-1])} (return code {inst.problem_data.return_code})"
        )
    sd = np.maximum(sd, 0.0)
    sd[0] = sd[-1] = 0.0
    seg.sd = sd
    seg.ts, seg.us = _const_accel(seg.grid, sd)
    seg.traj = ta.parametrizer.ParametrizeConstAccel(seg.path, seg.grid, sd)
    seg.duration = float(seg.ts[-1])


def _check_duration(seg: _Seg, dt: float) -> None:
    """Refuse a segment too long to sample at the control period (before sampling it)."""
    n = seg.duration / dt
    if n > MAX_SAMPLES:
        where = f"stroke {seg.stroke}" if seg.kind is SegmentKind.STROKE else "an air move"
        raise PlanningError(
            f"{where} (poses {int(seg.idx[0])}-{int(seg.idx[-1])}) takes {seg.duration:.4g} s: "
            f"{n:.3g} samples at the {1e3 * dt:g} ms control period exceed the limit of "
            f"{MAX_SAMPLES:,} (stack.motion.timing.MAX_SAMPLES); check the gun speed, the robot's "
            "joint limits and planner.timing.control_period_s (in s)"
        )


def _dense_times(duration: float, n: int):
    """``np.linspace(0, duration, n)`` in blocks of at most ``_CHUNK`` samples."""
    if n <= _CHUNK:
        yield np.linspace(0.0, duration, n)
        return
    for a in range(0, n, _CHUNK):
        yield np.minimum(duration * np.arange(a, min(n, a + _CHUNK)) / (n - 1), duration)


def _limit_ratios(seg: _Seg, vel: np.ndarray, acc: np.ndarray, dt: float):
    """Max |qd|/vel and |qdd|/acc over a dense sampling of the timed segment."""
    n = max(50, int(math.ceil(seg.duration / (dt / 4))))
    rv = ra = 0.0
    for t in _dense_times(seg.duration, n):
        s, sd, u = _s_at_t(seg, t)
        qs, qss = seg.path(s, 1), seg.path(s, 2)
        qd = np.abs(qs * sd[:, None])
        qdd = np.abs(qss * (sd**2)[:, None] + qs * u[:, None])
        rv, ra = max(rv, float(np.max(qd / vel))), max(ra, float(np.max(qdd / acc)))
    return rv, ra


def _time_segment_checked(seg: _Seg, model: RobotModel, opt: TimingOptions) -> None:
    """Time a segment; tighten the planning limits until dense sampling respects the
    true limits (TOPP-RA enforces them at gridpoints only)."""
    vel_true, acc_true = model.velocity_limits, model.acceleration_limits
    kv = ka = opt.limit_margin
    for _ in range(5):
        _time_segment(seg, model, opt, vel_true * kv, acc_true * ka)
        _check_duration(seg, opt.control_period_s)
        rv, ra = _limit_ratios(seg, vel_true, acc_true, opt.control_period_s)
        if rv <= opt.limit_margin + 0.02 and ra <= opt.limit_margin + 0.02:
            return
        if rv > opt.limit_margin + 0.02:
            kv *= opt.limit_margin / rv
        if ra > opt.limit_margin + 0.02:
            ka *= opt.limit_margin / ra


def _painted_mask(seg: _Seg, s: np.ndarray) -> np.ndarray:
    m = np.zeros(len(s), dtype=bool)
    for a, b in seg.paint_spans:
        m |= (s >= a - 1e-9) & (s <= b + 1e-9)
    return m


def _check_stroke_speed(seg: _Seg, model: RobotModel, dt: float):
    """Sample a stroke; return (min ratio, s at min, achieved, target) on the painted part."""
    n = max(50, int(math.ceil(seg.duration / (dt / 2))))
    worst = None
    for t in _dense_times(seg.duration, n):
        s, sd, _ = _s_at_t(seg, t)
        mask = _painted_mask(seg, s)
        if not mask.any():
            continue
        s, sd = s[mask], sd[mask]
        speed = _tcp_ps_norm(model, seg.path, s) * sd
        target = np.interp(s, seg.grid, seg.v_target) * seg.scale
        ratio = speed / target
        i = int(np.argmin(ratio))
        if worst is None or ratio[i] < worst[0]:
            worst = (float(ratio[i]), float(s[i]), float(speed[i]), float(target[i]))
    return worst if worst is not None else (1.0, 0.0, math.nan, math.nan)


def _limiting(seg: _Seg, s: float, vel: np.ndarray, names) -> str:
    qs = np.abs(seg.path(np.array([s]), 1)[0])
    _, sd, _ = _s_at_t(seg, np.array([_t_at_s(seg, s)]))
    with np.errstate(divide="ignore"):
        sd_max = np.min(np.where(qs > 1e-12, vel / qs, np.inf))
        j = int(np.argmin(np.where(qs > 1e-12, vel / qs, np.inf)))
    if sd[0] >= 0.97 * sd_max:
        return f"velocity limit of {names[j]}"
    return "joint acceleration limits: lead-in/lead-out too short or path too curved"


def _build_segments(model, gun: GunPath, jp: JointPath, keep: np.ndarray) -> list[_Seg]:
    from toppra.interpolator import SplineInterpolator

    sid = np.asarray(gun.stroke_id, dtype=int)
    kept = np.nonzero(keep)[0]
    if len(kept) < 2:
        raise PlanningError("fewer than two usable poses: nothing to time")
    ks = sid[kept]
    runs = []
    start = 0
    for i in range(1, len(kept) + 1):
        if i == len(kept) or ks[i] != ks[start]:
            runs.append((start, i, int(ks[start])))
            start = i
    q = jp.q
    pts, _ = model.tcp_points_axes(q[kept])
    pos = {int(k): pts[j] for j, k in enumerate(kept)}
    segs: list[_Seg] = []

    def add(kind, stroke, idx):
        idx = np.asarray(idx, dtype=int)
        if kind is SegmentKind.STROKE:
            p = np.array([pos[int(i)] for i in idx])
            d = np.linalg.norm(np.diff(p, axis=0), axis=1)
        else:
            d = np.linalg.norm(np.diff(q[idx], axis=0), axis=1)
        keep_w = np.concatenate([[True], d > 1e-7])
        idx, d = idx[keep_w], d[keep_w[1:]]
        if len(idx) < 2:
            return
        ss = np.concatenate([[0.0], np.cumsum(d)])
        seg = _Seg(kind, stroke, idx, ss)
        seg.path = SplineInterpolator(ss, q[idx], bc_type="not-a-knot")
        if kind is SegmentKind.STROKE:
            v = np.asarray(gun.speed_m_s, float)[idx]
            if not np.all(np.isfinite(v) & (v > 0)):
                raise PlanningError(f"stroke {stroke}: speed_m_s must be > 0 on every pose")
            on = np.asarray(gun.valve_on, bool)[idx]
            j = 0
            while j < len(on):
                if on[j]:
                    k = j
                    while k + 1 < len(on) and on[k + 1]:
                        k += 1
                    seg.paint_spans.append((float(ss[j]), float(ss[k])))
                    j = k + 1
                else:
                    j += 1
            seg.v_way = v
        segs.append(seg)

    for r, (a, b, s_id) in enumerate(runs):
        idx = kept[a:b]
        if s_id >= 0:
            if r > 0 and runs[r - 1][2] >= 0:  # stroke follows stroke: straight air move
                add(SegmentKind.AIR, -1, [kept[a - 1], kept[a]])
            add(SegmentKind.STROKE, s_id, idx)
        else:
            lo = [kept[a - 1]] if a > 0 else []
            hi = [kept[b]] if b < len(kept) else []
            add(SegmentKind.AIR, -1, lo + list(idx) + hi)
    return segs


def resolve_valve_delays(gun, opt: TimingOptions) -> ValveDelays:
    """The valve delays a plan is made for (``planner.timing`` overrides, else the gun
    spec); the trajectory file carries the result."""
    return ValveDelays.resolve(gun, opt.valve_open_delay_s, opt.valve_close_delay_s)


def _start_dwell(first, open_delay_s: float, dt: float) -> float:
    """Rest (a whole number of periods) before the first segment so that its valve opens at
    the second sample at the earliest."""
    if first.kind is not SegmentKind.STROKE or not first.paint_spans:
        return 0.0
    open_t = _t_at_s(first, first.paint_spans[0][0]) - open_delay_s
    return float(max(0, math.ceil((dt - open_t) / dt - 1e-9)) * dt)


def time_joint_path(
    model: RobotModel,
    gun: GunPath,
    joint_path: JointPath,
    options: TimingOptions | None = None,
) -> TimedTrajectory:
    """TOPP-RA timing of a solved joint path, sampled and verified at the control period:
    segments → time each (re-time strokes whose speed cannot be held) → sample → valve
    schedule → verify."""
    opt = options or TimingOptions()
    t_start = time.perf_counter()
    keep, skipped = _kept_poses(gun, joint_path, opt)
    segs = _build_segments(model, gun, joint_path, keep)
    issues = _time_segments(segs, model, gun, opt)
    delays = resolve_valve_delays(model.description.gun, opt)
    smp = _sample(segs, model, opt, delays)
    warnings: list[str] = []
    events, valve = _valve_schedule(segs, smp.times, delays, warnings)
    report, seg_target = _verify(segs, smp, model, opt, issues, warnings, skipped)
    report = dataclasses.replace(report, seconds=time.perf_counter() - t_start)
    seg_infos = tuple(
        SegmentTiming(
            kind=s.kind,
            stroke=s.stroke,
            pose_start=int(s.idx[0]),
            pose_stop=int(s.idx[-1]),
            t_start_s=s.t0,
            duration_s=s.duration,
            speed_scale=s.scale,
            gridpoints=len(s.grid),
        )
        for s in segs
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
        target_speed_m_s=seg_target,
        stroke_id=smp.stroke_id,
        painted=smp.painted,
        valve_events=tuple(events),
        segments=seg_infos,
        report=report,
        valve_delays=delays,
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


def _time_segments(segs, model: RobotModel, gun: GunPath, opt: TimingOptions) -> list[SpeedIssue]:
    """TOPP-RA on every segment; a stroke whose gun speed cannot be held is re-timed at the
    speed that can (``reduce``) or refused (``raise``). Returns the speed issues."""
    dt = float(opt.control_period_s)
    vel = model.velocity_limits * opt.limit_margin
    patches = {i: int(st.patch) for i, st in enumerate(gun.strokes)}
    issues: list[SpeedIssue] = []
    for seg in segs:
        seg.grid = _grid(seg.ss, opt.grid_per_knot)
        if seg.kind is SegmentKind.STROKE:
            seg.v_target = np.interp(seg.grid, seg.ss, seg.v_way)
        _time_segment_checked(seg, model, opt)
        if seg.kind is not SegmentKind.STROKE or not seg.paint_spans:
            continue
        ratio, s_bad, got, want = _check_stroke_speed(seg, model, dt)
        if ratio >= 1.0 - opt.speed_tolerance:
            continue
        paint0 = min(a for a, _ in seg.paint_spans)
        limiting = _limiting(seg, s_bad, vel, model.joint_names)
        # The reachable speed: re-time at a reduced speed until it holds (in both modes, so
        # "raise" reports the speed that can be held, not the target).
        scale = ratio * opt.speed_margin
        held = False
        for _ in range(4):
            seg.scale = scale
            _time_segment_checked(seg, model, opt)
            r2, *_ = _check_stroke_speed(seg, model, dt)
            if r2 >= 1.0 - opt.speed_tolerance / 2:
                held = True
                break
            scale *= r2 * opt.speed_margin
        retimed = held and opt.on_unreachable_speed is UnreachableSpeed.REDUCE
        issue = SpeedIssue(
            stroke=seg.stroke,
            patch=patches.get(seg.stroke, -1),
            arc_position_m=s_bad - paint0,
            target_speed_m_s=want,
            achieved_speed_m_s=got,
            shortfall_fraction=1.0 - ratio,
            reachable_speed_m_s=want * seg.scale,
            limiting=limiting,
            retimed=retimed,
        )
        if opt.on_unreachable_speed is UnreachableSpeed.RAISE:
            raise PlanningError(
                f"{issue.message()} (on_unreachable_speed is 'raise'; 'reduce' re-times the "
                "stroke at the reachable speed)"
            )
        issues.append(issue)

    return issues


@dataclass
class _Samples:
    """The program sampled at the control period (sample k at k * period)."""

    times: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    stroke_id: np.ndarray
    painted: np.ndarray
    which: np.ndarray  # segment of each sample
    total: float  # program duration (s)
    tcp: np.ndarray
    speed: np.ndarray


def _sample(segs, model: RobotModel, opt: TimingOptions, delays: ValveDelays) -> _Samples:
    """Lay the segments end to end on one time axis and sample them every period."""
    dt = float(opt.control_period_s)
    # Global time axis and sampling. A program that starts on a stroke whose valve would open
    # before the first control sample (short lead-in, valve delay) starts with a dwell at the
    # first pose instead: a trajectory always begins with the valve shut.
    t = _start_dwell(segs[0], delays.open_s, dt)
    for seg in segs:
        seg.t0 = t
        t += seg.duration
    total = t
    if total / dt > MAX_SAMPLES:
        raise PlanningError(
            f"the timed program takes {total:.4g} s: {total / dt:.3g} samples at the "
            f"{1e3 * dt:g} ms control period exceed the limit of {MAX_SAMPLES:,} "
            "(stack.motion.timing.MAX_SAMPLES); check the gun speed, the robot's joint limits and "
            "planner.timing.control_period_s (in s)"
        )
    n_samples = int(math.floor(total / dt + 1e-9)) + 1
    times = np.arange(n_samples) * dt
    if times[-1] < total - 1e-12:
        times = np.append(times, times[-1] + dt)  # one more sample, at rest at the end
    n = model.num_joints
    Q = np.empty((len(times), n))
    QD = np.zeros_like(Q)
    QDD = np.zeros_like(Q)
    S_ID = np.full(len(times), -1, dtype=int)
    PAINT = np.zeros(len(times), dtype=bool)
    VT = np.full(len(times), np.nan)
    starts = np.array([s.t0 for s in segs])
    which = np.clip(np.searchsorted(starts, times, side="right") - 1, 0, len(segs) - 1)
    for k, seg in enumerate(segs):
        m = which == k
        if not m.any():
            continue
        tl = np.clip(times[m] - seg.t0, 0.0, seg.duration)
        s, sd, u = _s_at_t(seg, tl)
        qs, qss = seg.path(s, 1), seg.path(s, 2)
        Q[m] = seg.traj(tl) if len(tl) > 1 else seg.path(s)
        QD[m] = qs * sd[:, None]
        QDD[m] = qss * (sd**2)[:, None] + qs * u[:, None]
        if seg.kind is SegmentKind.STROKE:
            S_ID[m] = seg.stroke
            pm = _painted_mask(seg, s)
            PAINT[np.nonzero(m)[0][pm]] = True
            VT[np.nonzero(m)[0][pm]] = np.interp(s[pm], seg.grid, seg.v_target) * seg.scale
    Q[times >= total] = segs[-1].path(np.array([segs[-1].grid[-1]]))[0]
    QD[times >= total] = 0.0
    QDD[times >= total] = 0.0

    P, PD = model.tcp_motion(Q, QD)
    V = np.linalg.norm(PD, axis=1)
    return _Samples(times, Q, QD, QDD, S_ID, PAINT, which, float(total), P, V)


def _valve_schedule(segs, times: np.ndarray, delays: ValveDelays, warnings: list[str]):
    """Valve events advanced by the valve delays, and the valve command at every sample."""
    # Valve commands.
    od, cd = delays.open_s, delays.close_s
    events: list[ValveEvent] = []
    for seg in segs:
        for a, b in seg.paint_spans:
            t_on = seg.t0 + _t_at_s(seg, a)
            t_off = seg.t0 + _t_at_s(seg, b)
            open_t, close_t = t_on - od, t_off - cd
            if open_t < seg.t0 - 1e-9:
                warnings.append(
                    f"stroke {seg.stroke}: valve opens {seg.t0 - open_t:.3f} s "
                    f"before the stroke starts moving (lead-in too short for the "
                    f"{od:.3f} s opening delay)"
                )
            if close_t <= open_t:
                warnings.append(
                    f"stroke {seg.stroke}: painted part too short for the valve "
                    "delays; valve not opened"
                )
                continue
            events.append(ValveEvent(max(0.0, open_t), True, seg.stroke, t_on))
            events.append(ValveEvent(close_t, False, seg.stroke, t_off))
    events.sort(key=lambda e: e.time_s)
    valve = np.zeros(len(times), dtype=bool)
    for e_open, e_close in zip(events[0::2], events[1::2], strict=True):
        valve |= (times >= e_open.time_s) & (times < e_close.time_s)

    return events, valve


def _verify(segs, smp: _Samples, model, opt: TimingOptions, issues, warnings, skipped):
    """Limits, tool speed on painted samples and path lengths, checked at the period."""
    times, Q, QD, QDD = smp.times, smp.q, smp.qd, smp.qdd
    PAINT, S_ID, which, total, P, V = (
        smp.painted,
        smp.stroke_id,
        smp.which,
        smp.total,
        smp.tcp,
        smp.speed,
    )
    # Verification at the control period.
    lo, hi = model.position_lower, model.position_upper
    pos_ok = bool(np.all(Q >= lo - 1e-9) and np.all(Q <= hi + 1e-9))
    vr = np.max(np.abs(QD), axis=0) / model.velocity_limits
    ar = np.max(np.abs(QDD), axis=0) / model.acceleration_limits
    limits_ok = pos_ok and bool(np.all(vr <= 1.0 + 1e-6) and np.all(ar <= 1.0 + 1e-6))
    if not pos_ok:
        j = int(np.argmax(np.max(np.maximum(Q - hi, lo - Q), axis=0)))
        warnings.append(f"joint position limit exceeded on {model.joint_names[j]}")
    target = np.full(len(times), np.nan)
    seg_target = np.full(len(times), np.nan)
    for k, seg in enumerate(segs):
        m = (which == k) & PAINT
        if m.any():
            s, _, _ = _s_at_t(seg, np.clip(times[m] - seg.t0, 0, seg.duration))
            target[m] = np.interp(s, seg.grid, seg.v_target)  # the stroke's target speed
            seg_target[m] = target[m] * seg.scale
    within = np.abs(V[PAINT] / target[PAINT] - 1.0) <= opt.speed_tolerance
    frac = float(within.mean()) if PAINT.any() else 1.0
    step = np.linalg.norm(np.diff(P, axis=0), axis=1)
    in_stroke = (S_ID[1:] >= 0) & (S_ID[:-1] >= 0)
    lengths = {"spray": float(step[in_stroke].sum()), "transition": float(step[~in_stroke].sum())}
    spray_time = 0.0
    for seg in segs:
        for a, b in seg.paint_spans:
            spray_time += _t_at_s(seg, b) - _t_at_s(seg, a)
    report = TimingReport(
        cycle_time_s=float(total),
        spray_time_s=float(spray_time),
        path_length_m=lengths,
        samples=len(times),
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
    )
    return report, seg_target
