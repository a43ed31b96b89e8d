"""Where a robot stands so it reaches a part: the base-pose search of `spraystack place`, and
the reach diagnosis `plan` and `place` share.

Candidates: the cell's own base pose, then the mounts the user allows (floor, wall, ceiling),
x, y, z and yaw within bounds (by default the part's box grown by the arm's reach).

1. **Coarse screen.** One robot model at the identity base; per candidate the sampled target
   poses (every stroke's ends and middle, then farthest-point fill) are moved into the base
   frame and solved by IK with the joint limits shrunk by ``joint_margin_deg``. A solution
   also needs margin to singularities (smallest singular value of the TCP Jacobian, angular
   rows scaled by ``SINGULAR_LENGTH_M``). Targets beyond the arm's longest reach count as
   failures without IK; a candidate stops as soon as it has failed more targets than the best
   so far. Score: share of targets reached with margin, then a cycle-time proxy (joint travel
   along the sampled strokes and between them, at the velocity limits).
2. **Local refinement** around the best candidates, then a dense sample of the best few.
3. **The plan itself** on the best of those (``verify``, supplied by the job: `plan`'s own
   chain, so "found" means `plan` accepts the cell), until one is accepted that paints every
   stroke at its speed; the cell's own base pose last unless such a one was. Ranked by
   acceptance, then strokes slowed, then cycle time.

The arm's *reach* here is the workspace the part can use (:func:`robot_reach`): a high
percentile of the base-to-TCP distance with the gun aimed as the part needs it, not the
longest stretch with the arm pointing straight up.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from stack.errors import ConfigError
from stack.motion.options import IKOptions, PlaceOptions

MOUNT_RPY_DEG = {"floor": (0.0, 0.0), "ceiling": (180.0, 0.0), "wall": (90.0, 0.0)}
#: angular Jacobian rows are scaled by this length so both halves read in metres
SINGULAR_LENGTH_M = 0.2
#: smallest singular value (m/rad) of that Jacobian a pose needs to count as reached
MIN_SINGULAR_M = 0.02
#: the reach: this quantile of the base-to-TCP distance over the samples aimed as needed ...
REACH_QUANTILE = 0.95
#: ... aimed: the spray axis within this angle of a direction the part needs
REACH_AIM_DEG = 30.0


@dataclass(frozen=True)
class BasePose:
    """A base pose: a mount (its roll and pitch) turned by ``yaw_deg`` about the cell's z.
    ``roll_pitch_deg`` holds a cell's own pose that is no standard mount (mount "cell")."""

    mount: str
    xyz: tuple[float, float, float]
    yaw_deg: float
    roll_pitch_deg: tuple[float, float] | None = None
    given: bool = False  # the cell's own base pose

    @classmethod
    def of(cls, pose: dict) -> BasePose:
        """The cell config's ``{xyz, rpy_deg}`` as a candidate (``given``)."""
        r, p, y = (float(v) for v in pose["rpy_deg"])
        xyz = tuple(float(v) for v in pose["xyz"])
        for mount, rp in MOUNT_RPY_DEG.items():
            if np.allclose((r, p), rp, atol=1e-6):
                return cls(mount, xyz, y, given=True)
        return cls("cell", xyz, y, (r, p), given=True)

    @property
    def rpy_deg(self) -> tuple[float, float, float]:
        r, p = self.roll_pitch_deg or MOUNT_RPY_DEG[self.mount]
        return (r, p, self.yaw_deg)

    def as_dict(self) -> dict:
        """As a cell config's ``robot.base_pose`` (plain floats: YAML and JSON take them)."""
        return {
            "xyz": [round(float(v), 4) for v in self.xyz],
            "rpy_deg": [round(float(v), 3) for v in self.rpy_deg],
        }

    def transform(self):
        from stack.motion.robot import as_transform

        return as_transform({"xyz": list(self.xyz), "rpy_deg": list(self.rpy_deg)})

    def label(self) -> str:
        where = f"{self.mount} at {self.as_dict()['xyz']} m, yaw {self.yaw_deg:.1f}°"
        return f"the cell's own base pose ({where})" if self.given else f"base pose {where}"


@dataclass(frozen=True)
class PlanCheck:
    """What `plan` says of a candidate (see ``verify`` of :func:`search_base_pose`)."""

    accepted: bool
    message: str = ""  # the plan's refusal, one line ("" when accepted)
    cycle_time_s: float | None = None
    slowed_strokes: int = 0  # strokes the timing had to paint slower than planned
    # the part's poses (cell frame), their stroke, and which the planner's IK solved
    points: np.ndarray | None = None
    stroke_of: np.ndarray | None = None
    reached: np.ndarray | None = None

    @property
    def ik_fraction(self) -> float | None:
        return None if self.reached is None else float(np.mean(self.reached))


#: finalists whose dense sample is this close below the goal are planned too
FULL_CHECK_SLACK = 0.03
#: screening stages, cheapest first (see search_base_pose)
STAGES = ("coarse", "medium", "dense")


@dataclass
class Candidate:
    pose: BasePose
    #: share of a stage's sampled targets reached with margin (an upper bound if ``pruned``)
    scores: dict[str, float] = field(default_factory=dict)
    pruned: set[str] = field(default_factory=set)
    targets: dict[str, int] = field(default_factory=dict)
    cycle_proxy_s: float = math.inf
    plan: PlanCheck | None = None  # the plan's verdict, for the finalists planned

    @property
    def fraction(self) -> float:
        """The share reached at the most thorough stage it went through."""
        for stage in reversed(STAGES):
            if stage in self.scores:
                return self.scores[stage]
        return 0.0

    @property
    def accepted(self) -> bool:
        return self.plan is not None and self.plan.accepted

    def key(self):
        p = self.plan
        planned = -1 if p is None else int(p.accepted)
        slowed = 0 if p is None else p.slowed_strokes
        cycle = math.inf if p is None or p.cycle_time_s is None else p.cycle_time_s
        stages = tuple(self.scores.get(s, -1.0) for s in reversed(STAGES))
        return (planned, -slowed, -cycle, *stages, -self.cycle_proxy_s)

    def to_dict(self) -> dict:
        p = self.plan
        return {
            "mount": self.pose.mount,
            "base_pose": self.pose.as_dict(),
            "cell_base_pose": self.pose.given,
            "sampled_reached_fraction": {
                k: round(v, 4) for k, v in self.scores.items() if k not in self.pruned
            },
            "sampled_targets": self.targets,
            "cycle_proxy_s": None
            if not math.isfinite(self.cycle_proxy_s)
            else round(self.cycle_proxy_s, 2),
            "planned": p is not None,
            "plan_accepted": None if p is None else p.accepted,
            "plan_refusal": None if p is None or p.accepted else p.message,
            "full_check_fraction": None if p is None else p.ik_fraction,
            "cycle_time_s": None if p is None else p.cycle_time_s,
            "slowed_strokes": 0 if p is None else p.slowed_strokes,
        }


# ---------------------------------------------------------------- robot reach


def _random_tcp(model, samples: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    lo, hi = model.position_lower, model.position_upper
    qs = rng.uniform(lo, hi, size=(samples, len(lo)))
    qs[0] = model.home
    return model.tcp_points_axes(qs)


def longest_reach(model, samples: int = 3000, seed: int = 0) -> float:
    """Largest distance from the base frame origin to the TCP over random configurations
    (m), a little above the sampled maximum: an upper bound (the screen counts a target
    farther than this as failed without IK)."""
    pts, _ = _random_tcp(model, samples, seed)
    return float(np.linalg.norm(pts - model.X_WB.translation(), axis=1).max() * 1.01)


def robot_reach(model, directions=None, samples: int = 3000, seed: int = 0) -> float:
    """The workspace the part can use (m from the base): the :data:`REACH_QUANTILE` of the
    base-to-TCP distance over random configurations whose spray axis is within
    :data:`REACH_AIM_DEG` of one of ``directions`` (cell frame, from the gun to the part;
    default: straight down). Fewer than 50 such samples: the quantile over all of them."""
    pts, axes = _random_tcp(model, samples, seed)
    d = np.array([[0.0, 0.0, -1.0]]) if directions is None else np.atleast_2d(directions)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    aimed = (axes @ d.T).max(axis=1) >= math.cos(math.radians(REACH_AIM_DEG))
    dist = np.linalg.norm(pts - model.X_WB.translation(), axis=1)
    use = dist[aimed] if aimed.sum() >= 50 else dist
    return float(np.quantile(use, REACH_QUANTILE))


def spray_directions(axes: np.ndarray, count: int = 64) -> np.ndarray:
    """A spread subset of the part's gun axes (cell frame), for :func:`robot_reach`."""
    axes = np.asarray(axes, float)
    if len(axes) <= count:
        return axes
    idx = [0]
    dist = np.linalg.norm(axes - axes[0], axis=1)
    for _ in range(count - 1):
        k = int(np.argmax(dist))
        if dist[k] < 1e-3:
            break
        idx.append(k)
        dist = np.minimum(dist, np.linalg.norm(axes - axes[k], axis=1))
    return axes[idx]


# ---------------------------------------------------------------- target sampling


def stroke_targets(strokes) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every stroke pose: points (N, 3), axes (N, 3), stroke index (N,), surface points."""
    pts = np.vstack([s.points for s in strokes])
    axes = np.vstack([s.axes for s in strokes])
    sid = np.concatenate([np.full(len(s.points), k) for k, s in enumerate(strokes)])
    surf = np.vstack([s.surface_points for s in strokes])
    return pts, axes, sid, surf


def sample_targets(strokes, count: int, per_stroke: int = 5) -> np.ndarray:
    """Indices into :func:`stroke_targets`: ``per_stroke`` evenly spaced poses of every stroke
    (its ends first; the cycle proxy walks them in this order), then farthest-point fill up to
    ``count``."""
    idx, start = [], 0
    fractions = np.linspace(0, 1, max(2, per_stroke))
    for s in strokes:
        n = len(s.points)
        idx += sorted({start + round(f * (n - 1)) for f in fractions})
        start += n
    pts = np.vstack([s.points for s in strokes])
    if len(idx) < count:
        chosen = np.zeros(len(pts), bool)
        chosen[idx] = True
        d = np.min(np.linalg.norm(pts[:, None, :] - pts[idx][None, :, :], axis=2), axis=1)
        while len(idx) < min(count, len(pts)):
            k = int(np.argmax(np.where(chosen, -1.0, d)))
            if d[k] <= 0:
                break
            idx.append(k)
            chosen[k] = True
            d = np.minimum(d, np.linalg.norm(pts - pts[k], axis=1))
    return np.asarray(idx, int)


# ---------------------------------------------------------------- per-pose check


class ReachScreen:
    """IK with margins on one robot model at the identity base (targets are moved into the
    base frame), for many candidate base poses without rebuilding anything."""

    def __init__(self, model, ik: IKOptions, place: PlaceOptions, margins: bool = True):
        from stack.motion.kinematics import GunPoseIK
        from stack.motion.plant import ENVIRONMENT_FRAME

        margin = math.radians(place.joint_margin_deg) if margins else 0.0
        self.model = model
        self.ik = GunPoseIK(
            model,
            IKOptions(
                position_tol_m=ik.position_tol_m,
                angle_tol_deg=ik.angle_tol_deg,
                joint_limit_margin_rad=max(margin, ik.joint_limit_margin_rad),
                min_distance_m=None,
            ),
        )
        self.rng = np.random.default_rng(place.seed)
        self.longest = longest_reach(model)
        self.vmax = model.velocity_limits
        self.min_distance = ik.min_distance_m if model.has_collision_environment else None
        self._cell = None
        if model.plant.HasFrameNamed(ENVIRONMENT_FRAME):
            self._cell = model.plant.GetFrameByName(ENVIRONMENT_FRAME)
        self.margins = margins
        self.last_limits: list[tuple[str, ...]] = []

    def move_cell(self, X_WB) -> None:
        """Stand the robot at ``X_WB``: the cell (part, obstacles) moves to X_WB⁻¹."""
        if self._cell is not None:
            self._cell.SetPoseInParentFrame(self.ik.ctx, X_WB.inverse())

    def clear(self, q: np.ndarray) -> bool:
        if self.min_distance is None:
            return True
        d, _ = self.model.clearance(q, self.ik.ctx, self.min_distance + 0.01)
        return d >= self.min_distance

    def singular_ok(self, q: np.ndarray) -> bool:
        from pydrake.multibody.tree import JacobianWrtVariable

        plant, ctx = self.model.plant, self.ik.ctx
        plant.SetPositions(ctx, q)
        w = plant.world_frame()
        J = plant.CalcJacobianSpatialVelocity(
            ctx, JacobianWrtVariable.kQDot, self.model.tcp_frame, np.zeros(3), w, w
        )
        J = np.vstack([J[:3] * SINGULAR_LENGTH_M, J[3:]])
        return float(np.linalg.svd(J, compute_uv=False)[-1]) >= MIN_SINGULAR_M

    def solve(self, point, axis, seed, restarts: int) -> tuple[bool, np.ndarray]:
        """IK for one target (base frame): from ``seed``, home, then random seeds."""
        ik = self.ik
        ik.set_target(point, axis)
        seeds = [] if seed is None else [seed]
        seeds += [self.model.home]
        seeds += [self.rng.uniform(ik.lower, ik.upper) for _ in range(restarts)]
        last = None
        for s in seeds:
            a = ik.solve(s, None)
            last = a
            if a.ok and (not self.margins or self.singular_ok(a.q)) and self.clear(a.q):
                return True, a.q
        return False, last.q

    def limit_joints(self, q: np.ndarray) -> tuple[str, ...]:
        near = (q - self.ik.lower < 1e-3) | (self.ik.upper - q < 1e-3)
        return tuple(n for n, f in zip(self.model.joint_names, near, strict=True) if f)

    def evaluate(
        self,
        cand: Candidate,
        stage: str,
        pts: np.ndarray,
        axes: np.ndarray,
        speed: np.ndarray | None = None,
        bound: int | None = None,
        restarts: int = 0,
    ) -> np.ndarray | None:
        """Solve the targets ``pts``/``axes`` (cell frame, in cycle order) from ``cand``'s base
        pose; stop once more than ``bound`` have failed (the score is then an upper bound).
        ``speed``: gun speed from each target to the next in its stroke (nan: air move).
        Returns the reached mask (None if cut short)."""
        X = cand.pose.transform()
        self.move_cell(X)
        R = X.rotation().matrix()
        p_b = (pts - X.translation()) @ R
        a_b = axes @ R
        n = len(pts)
        far = np.linalg.norm(p_b - self.model.X_WB.translation(), axis=1) > self.longest
        cand.targets[stage] = n
        failed = int(far.sum())
        ok = np.zeros(n, bool)
        qs = np.full((n, len(self.vmax)), np.nan)
        self.last_limits = []
        prev = None
        for i in range(n):
            if bound is not None and failed > bound:
                cand.scores[stage] = (n - failed) / n
                cand.pruned.add(stage)
                return None
            if far[i]:
                continue
            good, q = self.solve(p_b[i], a_b[i], prev, restarts)
            if good:
                ok[i] = True
                qs[i] = prev = q
            else:
                failed += 1
                self.last_limits.append(self.limit_joints(q))
        cand.scores[stage] = float(ok.mean())
        cand.pruned.discard(stage)
        cand.cycle_proxy_s = self.cycle_proxy(qs, pts, speed)
        return ok

    def cycle_proxy(self, qs: np.ndarray, pts: np.ndarray, speed) -> float:
        """Seconds for the sampled program: per step between reached targets the longer of
        the painting time at the gun speed and the joints' time at their velocity limits
        (an air move: the joints' time). Slow strokes (near a singularity, a long way round)
        score worse."""
        good = np.flatnonzero(~np.isnan(qs[:, 0]))
        if len(good) < 2:
            return math.inf
        a, b = good[:-1], good[1:]
        joint_t = (np.abs(qs[b] - qs[a]) / self.vmax).max(axis=1)
        if speed is None:
            return float(joint_t.sum())
        v = np.asarray(speed)[a]
        paint_t = np.where(
            np.isfinite(v) & (b == a + 1), np.linalg.norm(pts[b] - pts[a], axis=1) / v, 0.0
        )
        return float(np.maximum(joint_t, np.nan_to_num(paint_t)).sum())


# ---------------------------------------------------------------- candidates


def _bounds(place: PlaceOptions, lo: np.ndarray, hi: np.ndarray, reach: float):
    c = 0.5 * (lo + hi)
    default = {
        "x_m": (c[0] - reach, c[0] + reach),
        "y_m": (c[1] - reach, c[1] + reach),
        "z_m": (lo[2] - reach, hi[2] + reach),
    }
    return {k: getattr(place, k) or v for k, v in default.items()}


def mount_allowed(mount: str, xyz, lo: np.ndarray, hi: np.ndarray, clearance: float) -> bool:
    """Where a mount can physically be: a floor pedestal or a wall bracket beside the part
    (its footprint grown by ``clearance``), a ceiling mount above it."""
    x, y, z = xyz
    if mount == "ceiling":
        return z >= hi[2] + clearance
    beside = (
        x < lo[0] - clearance
        or x > hi[0] + clearance
        or y < lo[1] - clearance
        or y > hi[1] + clearance
    )
    return bool(beside)


def candidate_poses(
    place: PlaceOptions, bounds: dict, lo, hi, rng: np.random.Generator
) -> list[BasePose]:
    """Quasi-random (Sobol) base poses per allowed mount, clear of the part's box."""
    from scipy.stats import qmc

    out = []
    per_mount = max(8, place.candidates // len(place.mounts))
    for m, mount in enumerate(place.mounts):
        sob = qmc.Sobol(4, scramble=True, seed=int(rng.integers(1 << 31)) + m)
        u = sob.random(1 << int(math.ceil(math.log2(per_mount * 2))))
        for row in u:
            x = bounds["x_m"][0] + row[0] * (bounds["x_m"][1] - bounds["x_m"][0])
            y = bounds["y_m"][0] + row[1] * (bounds["y_m"][1] - bounds["y_m"][0])
            z = bounds["z_m"][0] + row[2] * (bounds["z_m"][1] - bounds["z_m"][0])
            yaw = place.yaw_deg[0] + row[3] * (place.yaw_deg[1] - place.yaw_deg[0])
            xyz = np.array([x, y, z])
            if not mount_allowed(mount, xyz, lo, hi, place.part_clearance_m):
                continue
            out.append(BasePose(mount, (float(x), float(y), float(z)), float(yaw)))
            if sum(p.mount == mount for p in out) >= per_mount:
                break
    return out


def standard_poses(place: PlaceOptions, bounds: dict, lo, hi, reach: float) -> list[BasePose]:
    """Where a cell designer would try first: hanging above the part's middle (a little off
    it, at a few heights), standing or hanging at the middle of each side facing the part."""
    c = 0.5 * (lo + hi)
    out = []
    for mount in place.mounts:
        if mount == "ceiling":
            for h in (0.45, 0.55, 0.65):
                for dx, dy in ((0, 0), (0.06, 0), (-0.06, 0), (0, 0.06), (0, -0.06)):
                    xyz = (c[0] + dx * reach, c[1] + dy * reach, hi[2] + h * reach)
                    out += [BasePose(mount, xyz, yaw) for yaw in (0.0, 90.0)]
            continue
        for side in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            half = 0.5 * (hi - lo)[:2] @ np.abs(side)
            facing = math.degrees(math.atan2(-side[1], -side[0]))
            for gap in (0.25, 0.4):
                for dz in (-0.3, 0.0, 0.3):
                    d = half + place.part_clearance_m + gap * reach
                    xyz = (c[0] + side[0] * d, c[1] + side[1] * d, c[2] + dz * reach)
                    out.append(BasePose(mount, xyz, facing))
    inside = [
        p
        for p in out
        if mount_allowed(p.mount, p.xyz, lo, hi, place.part_clearance_m)
        and all(
            bounds[k][0] <= v <= bounds[k][1]
            for k, v in zip(("x_m", "y_m", "z_m"), p.xyz, strict=True)
        )
        and place.yaw_deg[0] <= p.yaw_deg <= place.yaw_deg[1]
    ]
    return inside


def _clip_pose(p: BasePose, place: PlaceOptions, bounds: dict) -> BasePose:
    x, y, z = (
        float(np.clip(v, *bounds[k])) for v, k in zip(p.xyz, ("x_m", "y_m", "z_m"), strict=True)
    )
    return BasePose(p.mount, (x, y, z), float(np.clip(p.yaw_deg, *place.yaw_deg)))


# ---------------------------------------------------------------- diagnosis


def _span(values: np.ndarray) -> str:
    a, b = float(values.min()), float(values.max())
    return f"{a:.2f}" if abs(b - a) < 0.005 else f"{a:.2f}…{b:.2f}"


def part_span_m(points: np.ndarray) -> float:
    """Largest distance between two target poses (on their convex hull)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = points[ConvexHull(points).vertices]
    except (QhullError, ValueError):
        hull = points
    if len(hull) > 2000:
        hull = hull[:: len(hull) // 2000 + 1]
    d = np.linalg.norm(hull[:, None, :] - hull[None, :, :], axis=2)
    return float(d.max())


def diagnose_unreached(
    points: np.ndarray,
    stroke_of: np.ndarray,
    patch_of_stroke: dict[int, int],
    unreached: np.ndarray,
    base_xyz: np.ndarray,
    reach: float,
    limit_joints: list[tuple[str, ...]] | None = None,
) -> str:
    """Where and why: the unreached area (cell frame), strokes and patches, the joints at
    their limits there, how far beyond the arm's reach (:func:`robot_reach`), and whether the
    part is simply too large for the arm. One sentence, for `plan` and `place`."""
    bad = np.flatnonzero(unreached)
    if not len(bad):
        return "every pose is reached"
    p = points[bad]
    strokes = sorted({int(s) for s in stroke_of[bad] if s >= 0})
    patches = sorted({patch_of_stroke.get(s, -1) for s in strokes} - {-1})
    parts = [
        f"{len(bad)} of {len(points)} poses not reached at x {_span(p[:, 0])}, "
        f"y {_span(p[:, 1])}, z {_span(p[:, 2])} m (cell frame"
        + (f"; strokes {strokes[:12]}" + ("..." if len(strokes) > 12 else "") if strokes else "")
        + (f", patches {patches}" if patches else "")
        + ")"
    ]
    dist = np.linalg.norm(p - base_xyz, axis=1)
    beyond = dist.max() - reach
    if beyond > 0:
        parts.append(
            f"the farthest is {beyond:.2f} m beyond the arm's reach ({reach:.2f} m from the base "
            f"at {np.round(base_xyz, 2).tolist()})"
        )
    else:
        parts.append(
            f"all are within the arm's reach ({reach:.2f} m; the nearest {dist.min():.2f} m from "
            "the base): the arm cannot hold the gun as asked there (too close to the base or "
            "its axis, a joint limit, or the part in the way)"
        )
    if limit_joints:
        counts: dict[str, int] = {}
        for names in limit_joints:
            for n in names:
                counts[n] = counts.get(n, 0) + 1
        if counts:
            j, c = max(counts.items(), key=lambda kv: kv[1])
            parts.append(f"{j} is at its limit at {c} of them")
    span = part_span_m(points)
    if span > 2 * reach:
        parts.append(
            f"the part is larger than the robot can reach from any base: its poses span "
            f"{span:.2f} m, the arm reaches {2 * reach:.2f} m across (short by "
            f"{span - 2 * reach:.2f} m)"
        )
    return "; ".join(parts)


def early_reach_check(model, cfg, paths, count: int = 60) -> None:
    """Before a plan's full IK: a sample of the stroke poses (ends, quarter points, spread
    fill) solved independently with restarts. An unreachable cell fails here in seconds, in
    one line that says where and why, and points to `spraystack place`. ``cfg``: the
    scenario (its ``planner.ik`` and ``robot.place``); ``paths``: its strokes."""
    from stack.errors import PlanningError

    screen = ReachScreen(model, cfg.planner.ik, cfg.robot.place, margins=False)
    pts, axes, sid, _ = stroke_targets(paths.strokes)
    idx = sample_targets(paths.strokes, count, per_stroke=5)
    ok = screen.evaluate(
        Candidate(BasePose("floor", (0.0, 0.0, 0.0), 0.0)),
        "early",
        pts[idx],
        axes[idx],
        None,
        None,
        restarts=3,
    )
    if ok.all():
        return
    patch_of = {k: int(s.patch) for k, s in enumerate(paths.strokes)}
    why = diagnose_unreached(
        pts[idx],
        sid[idx],
        patch_of,
        ~ok,
        model.X_WB.translation(),
        robot_reach(model, spray_directions(axes)),
        screen.last_limits,
    )
    raise PlanningError(
        f"IK (first pass over {len(idx)} sampled poses): {why}; move the robot "
        "(robot.base_pose) — `spraystack place CELL.yaml` searches a base pose that reaches "
        "the part"
    )


# ---------------------------------------------------------------- the search


@dataclass
class PlaceResult:
    best: Candidate
    ranked: list[Candidate]
    reach_m: float  # the workspace the part can use, from the best's mount (robot_reach)
    longest_reach_m: float  # the arm stretched as far as it goes
    threshold: float
    message: str  # the verdict, one line
    found: bool  # `plan` accepts the best base pose
    points: np.ndarray  # the poses the verdict is about (the plan's: all; else a sample)
    stroke_of: np.ndarray  # their stroke (-1: air move)
    reached: np.ndarray  # bool
    checked_by: str  # "full check" (the plan, every pose) or "dense sample"
    seconds: dict[str, float] = field(default_factory=dict)
    screened: int = 0

    def to_dict(self) -> dict:
        return {
            "found": self.found,
            "message": self.message,
            "threshold_fraction": self.threshold,
            "reach_m": round(self.reach_m, 4),
            "longest_reach_m": round(self.longest_reach_m, 4),
            "checked_by": self.checked_by,
            "best": self.best.to_dict(),
            "candidates": [c.to_dict() for c in self.ranked],
            "screened": self.screened,
            "seconds": {k: round(v, 3) for k, v in self.seconds.items()},
        }


def _distinct(cands: list[Candidate], count: int, radius: float) -> list[Candidate]:
    """The best ``count`` candidates, none within ``radius`` (and 30° yaw) of a better one."""
    picks: list[Candidate] = []
    for c in sorted(cands, key=Candidate.key, reverse=True):
        if all(
            c.pose.mount != p.pose.mount
            or np.linalg.norm(np.subtract(c.pose.xyz, p.pose.xyz)) > radius
            or abs((c.pose.yaw_deg - p.pose.yaw_deg + 180) % 360 - 180) > 30
            for p in picks
        ):
            picks.append(c)
        if len(picks) == count:
            break
    return picks


def search_base_pose(
    model,
    strokes,
    part_vertices: np.ndarray,
    ik: IKOptions,
    place: PlaceOptions,
    given: BasePose | None,
    verify: Callable[[BasePose], PlanCheck],
    progress: bool = False,
) -> PlaceResult:
    """The search of the module doc. ``model``: the robot at the identity base with the
    part as collision geometry on a movable frame; ``strokes``: the part's; ``given``: the
    cell's own base pose (always a candidate, planned if nothing better is accepted);
    ``verify(pose)``: what `plan` says of a base pose."""
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    screen = ReachScreen(model, ik, place)
    pts, axes, sid, _ = stroke_targets(strokes)
    speed_all = np.concatenate([s.speed_m_s for s in strokes])
    directions = spray_directions(axes)
    mounts = list(dict.fromkeys([*place.mounts, *([given.mount] if given else [])]))
    reach = {}
    for mount in mounts:  # the directions as the base of that mount sees them
        r, p = given.roll_pitch_deg if mount == "cell" else MOUNT_RPY_DEG[mount]
        R = BasePose(mount, (0.0, 0.0, 0.0), 0.0, (r, p)).transform().rotation().matrix()
        reach[mount] = robot_reach(model, directions @ R)
    widest = max(reach[m] for m in place.mounts)

    def targets(idx):
        v = speed_all[idx].copy()
        v[np.append(sid[idx][1:] != sid[idx][:-1], True)] = np.nan  # last of its stroke
        return pts[idx], axes[idx], v

    n_strokes = len(strokes)
    coarse = sample_targets(strokes, max(8, place.sample_poses // 2), per_stroke=2)
    medium = sample_targets(strokes, place.sample_poses, per_stroke=5)
    per = max(5, place.dense_poses // max(1, n_strokes))
    dense = sample_targets(strokes, place.dense_poses, per_stroke=per)
    lo, hi = part_vertices.min(axis=0), part_vertices.max(axis=0)
    bounds = _bounds(place, lo, hi, widest)
    rng = np.random.default_rng(place.seed)
    radius = 0.1 * widest
    seconds["setup"] = time.perf_counter() - t0

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(desc="place", unit="base pose", leave=False)

    def run_stage(cands, stage, idx, restarts, best_fail=None):
        """Evaluate ``cands``; each is cut short once it fails more than the best so far."""
        p, a, v = targets(idx)
        for c in cands:
            ok = screen.evaluate(c, stage, p, a, v, best_fail, restarts)
            if ok is not None:
                fails = int((~ok).sum())
                best_fail = fails if best_fail is None else min(best_fail, fails)
            if bar is not None:
                bar.update()
        return best_fail

    t0 = time.perf_counter()
    poses = standard_poses(place, bounds, lo, hi, widest)
    poses += candidate_poses(place, bounds, lo, hi, rng)
    own = Candidate(given) if given is not None else None
    cands = [Candidate(p) for p in poses]
    if not cands and own is None:
        raise ConfigError(
            "robot.place: no candidate base pose is clear of the part (floor and wall mounts "
            "stand beside it, ceiling mounts above it); widen x_m/y_m/z_m or lower "
            "part_clearance_m"
        )
    # most targets within reach first, so the bound prunes the rest early
    c_pts = pts[coarse]
    within = [
        int((np.linalg.norm(c_pts - np.asarray(c.pose.xyz), axis=1) <= widest).sum()) for c in cands
    ]
    cands = [cands[i] for i in np.argsort(within, kind="stable")[::-1]]
    if own is not None:  # screened in full, never cut short: its scores are reported
        run_stage([own], "coarse", coarse, restarts=0)
    run_stage(cands, "coarse", coarse, restarts=0)
    seconds["coarse"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    top = _distinct(cands, 24, radius)
    if own is not None:
        run_stage([own], "medium", medium, restarts=1)
    best_fail = run_stage(top, "medium", medium, restarts=1)
    refined: list[Candidate] = []
    scale = 1.0
    for _ in range(place.refine_rounds):  # around the best four, closer each round
        batch = []
        for c in _distinct(top + refined, 4, 0.5 * radius * scale):
            for _ in range(place.refine):
                d = rng.normal(0, 1, 4)
                xyz = np.asarray(c.pose.xyz) + d[:3] * radius * scale
                if mount_allowed(c.pose.mount, xyz, lo, hi, place.part_clearance_m):
                    pose = BasePose(c.pose.mount, tuple(xyz), c.pose.yaw_deg + 30 * scale * d[3])
                    batch.append(Candidate(_clip_pose(pose, place, bounds)))
        best_fail = run_stage(batch, "medium", medium, 1, best_fail)
        refined += batch
        scale *= 0.5
    seconds["medium"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    finalists = _distinct(top + refined, 5, radius)
    if own is not None:
        finalists.append(own)
    masks = {}
    dp, da, dv = targets(dense)
    for c in finalists:
        masks[id(c)] = (screen.evaluate(c, "dense", dp, da, dv, None, 2), screen.last_limits)
        if bar is not None:
            bar.update()
    seconds["dense"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    finalists.sort(key=Candidate.key, reverse=True)
    # the planner's IK follows each stroke (trust region, stroke repair), so it reaches a
    # little more than independent per-pose solves: plan those within FULL_CHECK_SLACK too
    hopeful = [
        c
        for c in finalists
        if c is not own and c.scores["dense"] >= place.min_reach_fraction - FULL_CHECK_SLACK
    ][: place.full_checks]
    if own is not None:
        hopeful.append(own)  # the cell as given: planned unless a better one is accepted
    for c in hopeful:  # until a plan paints every stroke at its speed
        if any(f.accepted and f.plan.slowed_strokes == 0 for f in finalists):
            break
        c.plan = verify(c.pose)
    if bar is not None:
        bar.close()
    seconds["full_check"] = time.perf_counter() - t0

    finalists.sort(key=Candidate.key, reverse=True)
    best = finalists[0]
    found = best.accepted
    if best.plan is not None and best.plan.reached is not None:
        p = best.plan
        points, stroke_of, reached, limits = p.points, p.stroke_of, p.reached, None
        share, by = float(np.mean(reached)), "full check"
    else:
        mask, limits = masks[id(best)]
        points, stroke_of, reached = dp, sid[dense], mask
        share, by = best.scores["dense"], "dense sample"
    best_reach = reach[best.pose.mount]
    where = best.pose.label()
    if found:
        message = (
            f"{where}: `spraystack plan` accepts it (every one of the part's "
            f"{len(points)} stroke poses and the moves between them; cycle "
            f"{best.plan.cycle_time_s:.1f} s)"
        )
    else:
        patch_of = {k: int(st.patch) for k, st in enumerate(strokes)}
        why = diagnose_unreached(
            points, stroke_of, patch_of, ~reached, np.asarray(best.pose.xyz), best_reach, limits
        )
        refusal = f"; `spraystack plan` says: {best.plan.message}" if best.plan else ""
        message = (
            f"no base pose that `spraystack plan` accepts (mounts tried: "
            f"{', '.join(place.mounts)}, and the cell's own): the best ({where}) reaches "
            f"{100 * share:.2f} % ({by}); {why}{refusal}"
        )
    ranked = finalists + [
        c for c in sorted(top + refined, key=Candidate.key, reverse=True) if c not in finalists
    ]
    return PlaceResult(
        best=best,
        ranked=ranked[:10],
        reach_m=best_reach,
        longest_reach_m=screen.longest,
        threshold=place.min_reach_fraction,
        message=message,
        found=found,
        points=np.asarray(points),
        stroke_of=np.asarray(stroke_of),
        reached=np.asarray(reached, bool),
        checked_by=by,
        seconds=seconds,
        screened=len(cands) + len(refined) + (own is not None),
    )
