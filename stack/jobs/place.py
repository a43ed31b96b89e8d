"""`spraystack place`: search a base pose from which the robot reaches the whole part.

Candidates: the mounts the user allows (floor, wall, ceiling), x, y, z and yaw within bounds
(robot.place in the cell config; by default the part's box grown by the arm's reach).

1. **Coarse screen.** One robot model at the identity base; per candidate the sampled target
   poses (every stroke's ends and middle, then farthest-point fill) are moved into the base
   frame and solved by IK with the joint limits shrunk by ``joint_margin_deg``. A solution
   also needs margin to singularities (smallest singular value of the TCP Jacobian, angular
   rows scaled by ``SINGULAR_LENGTH_M``). Targets beyond the arm's reach count as failures
   without IK; a candidate stops as soon as it has failed more targets than the best so far.
   Score: share of targets reached with margin, then a cycle-time proxy (joint travel along
   the sampled strokes and between them, at the velocity limits).
2. **Local refinement** around the best candidates.
3. **Full check** of the best few with the planner's own IK (every stroke pose, collision with
   the part on): the share of poses the plan will reach.

The best goes into a ready cell config; :func:`diagnose_unreached` says where and why poses
are not reached, for `place` and for `plan` alike.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stack.errors import ConfigError
from stack.motion.options import PlaceOptions
from stack.scenario import Scenario

MOUNT_RPY_DEG = {"floor": (0.0, 0.0), "ceiling": (180.0, 0.0), "wall": (90.0, 0.0)}
#: angular Jacobian rows are scaled by this length so both halves read in metres
SINGULAR_LENGTH_M = 0.2
#: smallest singular value (m/rad) of that Jacobian a pose needs to count as reached
MIN_SINGULAR_M = 0.02


@dataclass(frozen=True)
class BasePose:
    mount: str
    xyz: tuple[float, float, float]
    yaw_deg: float

    @property
    def rpy_deg(self) -> tuple[float, float, float]:
        r, p = MOUNT_RPY_DEG[self.mount]
        return (r, p, self.yaw_deg)

    def as_dict(self) -> dict:
        return {
            "xyz": [round(v, 4) for v in self.xyz],
            "rpy_deg": [round(v, 3) for v in self.rpy_deg],
        }

    def transform(self):
        from stack.motion.robot import as_transform

        return as_transform({"xyz": list(self.xyz), "rpy_deg": list(self.rpy_deg)})


#: finalists whose dense sample is this close below the goal get the full check too
FULL_CHECK_SLACK = 0.03
#: screening stages, cheapest first (see place_robot)
STAGES = ("coarse", "medium", "dense")


@dataclass
class Candidate:
    pose: BasePose
    #: share of a stage's sampled targets reached with margin (an upper bound if ``pruned``)
    scores: dict[str, float] = field(default_factory=dict)
    pruned: set[str] = field(default_factory=set)
    targets: dict[str, int] = field(default_factory=dict)
    cycle_proxy_s: float = math.inf
    full_fraction: float | None = None  # planner IK share, full check only
    cycle_time_s: float | None = None  # timed program (TOPP-RA), full check only
    slowed_strokes: int = 0  # strokes the timing had to paint slower than planned

    @property
    def fraction(self) -> float:
        """The share reached at the most thorough stage it went through."""
        for stage in reversed(STAGES):
            if stage in self.scores:
                return self.scores[stage]
        return 0.0

    def key(self):
        full = -1.0 if self.full_fraction is None else self.full_fraction
        cycle = math.inf if self.cycle_time_s is None else self.cycle_time_s
        stages = tuple(self.scores.get(s, -1.0) for s in reversed(STAGES))
        return (full, -self.slowed_strokes, -cycle, *stages, -self.cycle_proxy_s)

    def to_dict(self) -> dict:
        return {
            "mount": self.pose.mount,
            "base_pose": self.pose.as_dict(),
            "sampled_reached_fraction": {
                k: round(v, 4) for k, v in self.scores.items() if k not in self.pruned
            },
            "sampled_targets": self.targets,
            "cycle_proxy_s": None
            if not math.isfinite(self.cycle_proxy_s)
            else round(self.cycle_proxy_s, 2),
            "full_check_fraction": self.full_fraction,
            "cycle_time_s": self.cycle_time_s,
            "slowed_strokes": self.slowed_strokes,
        }


# ---------------------------------------------------------------- robot reach


def robot_reach(model, samples: int = 3000, seed: int = 0) -> float:
    """Largest distance from the base frame origin to the TCP over random configurations
    (m), a little above the sampled maximum. ``model`` must stand at the identity base."""
    rng = np.random.default_rng(seed)
    lo, hi = model.position_lower, model.position_upper
    qs = rng.uniform(lo, hi, size=(samples, len(lo)))
    qs[0] = model.home
    pts, _ = model.tcp_points_axes(qs)
    base = model.X_WB.translation()
    return float(np.linalg.norm(pts - base, axis=1).max() * 1.01)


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

    def __init__(self, model, cfg: Scenario, place: PlaceOptions, margins: bool = True):
        from stack.motion.kinematics import GunPoseIK
        from stack.motion.options import IKOptions

        ik = cfg.planner.ik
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
        self.reach = robot_reach(model)
        self.vmax = model.velocity_limits
        self.min_distance = ik.min_distance_m if model.has_collision_environment else None
        self._cell = None
        from stack.motion.plant import ENVIRONMENT_FRAME

        if model.plant.HasFrameNamed(ENVIRONMENT_FRAME):
            self._cell = model.plant.GetFrameByName(ENVIRONMENT_FRAME)
        self.margins = margins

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
        far = np.linalg.norm(p_b - self.model.X_WB.translation(), axis=1) > self.reach
        cand.targets[stage] = n
        failed = int(far.sum())
        ok = np.zeros(n, bool)
        qs = np.full((n, len(self.vmax)), np.nan)
        self.last_limits: list[tuple[str, ...]] = []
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


# ---------------------------------------------------------------- full check


def full_check(cfg: Scenario, desc, paths, pose: BasePose, progress: bool = False):
    """The planner's IK (collision with the part on) over the whole program from ``pose``,
    strokes in a greedy order, and — when every pose is reached — its TOPP-RA timing:
    (model, joint path, gun path, timed trajectory or None)."""
    from stack.errors import PlanningError
    from stack.jobs.plan import ordered_gun_path
    from stack.motion.kinematics import solve_gun_path
    from stack.motion.robot import build_robot_model
    from stack.motion.timing import time_joint_path

    model = build_robot_model(desc, base_pose=pose.as_dict(), workpiece=paths.workpiece.mesh)
    _, gp = ordered_gun_path(cfg, paths, model, method="greedy")
    jp = solve_gun_path(model, gp, cfg.planner.ik, seed_q=model.home, progress=progress)
    timed = None
    if jp.success_fraction == 1.0:
        try:
            timed = time_joint_path(model, gp, jp, cfg.planner.timing)
        except PlanningError:
            timed = None
    return model, jp, gp, timed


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
    their limits there, how far beyond the arm's reach, and whether the part is simply too
    large for the arm. One sentence, for `plan` and `place`."""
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


def early_reach_check(model, cfg: Scenario, paths, count: int = 60) -> None:
    """Before a plan's full IK: a sample of the stroke poses (ends, quarter points, spread
    fill) solved independently with restarts. An unreachable cell fails here in seconds, in
    one line that says where and why, and points to `spraystack place`."""
    from stack.errors import PlanningError

    screen = ReachScreen(model, cfg, cfg.robot.place, margins=False)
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
        screen.reach,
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
    reach_m: float
    threshold: float
    message: str  # the verdict, one line
    found: bool
    points: np.ndarray  # the poses the verdict is about (full check: all; else a sample)
    stroke_of: np.ndarray  # their stroke (-1: air move)
    reached: np.ndarray  # bool
    checked_by: str  # "full check" (the planner's IK on every pose) or "dense sample"
    paths: object = None
    seconds: dict[str, float] = field(default_factory=dict)
    screened: int = 0

    def to_dict(self) -> dict:
        return {
            "found": self.found,
            "message": self.message,
            "threshold_fraction": self.threshold,
            "reach_m": round(self.reach_m, 4),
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


def place_robot(cfg: Scenario, progress: bool = False, paths=None) -> PlaceResult:
    """Search the base pose (see the module doc): coarse screen of every candidate on a few
    poses, the best again on more (and refined around), a dense sample of the best few, then
    the planner's own IK and timing on every pose for those that pass the dense sample."""
    from stack.jobs.paths import plan_paths
    from stack.motion.robot import load_robot_description

    place = cfg.robot.place
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()
    if paths is None:
        paths = plan_paths(cfg, progress=False)
    seconds["paths"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    from stack.motion.robot import build_robot_model

    desc = load_robot_description(cfg.robot.robot_yaml())
    model = build_robot_model(desc, workpiece=paths.workpiece.mesh, movable_environment=True)
    screen = ReachScreen(model, cfg, place)
    pts, axes, sid, _ = stroke_targets(paths.strokes)
    speed_all = np.concatenate([s.speed_m_s for s in paths.strokes])

    def targets(idx):
        v = speed_all[idx].copy()
        v[np.append(sid[idx][1:] != sid[idx][:-1], True)] = np.nan  # last of its stroke
        return pts[idx], axes[idx], v

    n_strokes = len(paths.strokes)
    coarse = sample_targets(paths.strokes, max(8, place.sample_poses // 2), per_stroke=2)
    medium = sample_targets(paths.strokes, place.sample_poses, per_stroke=5)
    per = max(5, place.dense_poses // max(1, n_strokes))
    dense = sample_targets(paths.strokes, place.dense_poses, per_stroke=per)
    verts = paths.workpiece.mesh.vertices
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    bounds = _bounds(place, lo, hi, screen.reach)
    rng = np.random.default_rng(place.seed)
    radius = 0.1 * screen.reach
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
    poses = standard_poses(place, bounds, lo, hi, screen.reach)
    poses += candidate_poses(place, bounds, lo, hi, rng)
    cands = [Candidate(p) for p in poses]
    if not cands:
        raise ConfigError(
            "robot.place: no candidate base pose is clear of the part (floor and wall mounts "
            "stand beside it, ceiling mounts above it); widen x_m/y_m/z_m or lower "
            "part_clearance_m"
        )
    # most targets within reach first, so the bound prunes the rest early
    c_pts = pts[coarse]
    within = [
        int((np.linalg.norm(c_pts - np.asarray(c.pose.xyz), axis=1) <= screen.reach).sum())
        for c in cands
    ]
    cands = [cands[i] for i in np.argsort(within, kind="stable")[::-1]]
    run_stage(cands, "coarse", coarse, restarts=0)
    seconds["coarse"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    top = _distinct(cands, 24, radius)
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
    masks = {}
    dp, da, dv = targets(dense)
    for c in finalists:
        masks[id(c)] = (screen.evaluate(c, "dense", dp, da, dv, None, 2), screen.last_limits)
        if bar is not None:
            bar.update()
    seconds["dense"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    finalists.sort(key=Candidate.key, reverse=True)
    checked = {}
    # the planner's IK follows each stroke (trust region, stroke repair), so it reaches a
    # little more than independent per-pose solves: check those within FULL_CHECK_SLACK too
    hopeful = [
        c for c in finalists if c.scores["dense"] >= place.min_reach_fraction - FULL_CHECK_SLACK
    ]
    for c in hopeful[: place.full_checks]:
        _, jp, gp, timed = full_check(cfg, desc, paths, c.pose, progress=progress)
        on = np.asarray(gp.stroke_id) >= 0  # the part's poses; air moves paint nothing
        c.full_fraction = float(np.asarray(jp.success, bool)[on].mean())
        if timed is not None:
            c.cycle_time_s = float(timed.report.cycle_time_s)
            c.slowed_strokes = len(timed.report.speed_issues)
        checked[id(c)] = (jp, gp)
        if c.full_fraction >= place.min_reach_fraction:
            break  # the goal; a later finalist ranks lower on every sample
    if bar is not None:
        bar.close()
    seconds["full_check"] = time.perf_counter() - t0

    finalists.sort(key=Candidate.key, reverse=True)
    best = finalists[0]
    if id(best) in checked:
        jp, gp = checked[id(best)]
        on = np.asarray(gp.stroke_id) >= 0
        points, stroke_of = np.asarray(gp.points)[on], np.asarray(gp.stroke_id)[on]
        reached = np.asarray(jp.success, bool)[on]
        limits = [i.limit_joints for i in jp.report.issues]
        share, by = best.full_fraction, "full check"
    else:
        mask, limits = masks[id(best)]
        points, stroke_of, reached = dp, sid[dense], mask
        share, by = best.scores["dense"], "dense sample"
    found = best.full_fraction is not None and best.full_fraction >= place.min_reach_fraction
    where = f"{best.pose.mount} at {best.pose.as_dict()['xyz']} m, yaw {best.pose.yaw_deg:.1f}°"
    if found:
        message = (
            f"base pose {where} reaches {100 * share:.2f} % of the part's {len(points)} stroke "
            "poses (the planner's IK, collision on)"
        )
    else:
        patch_of = {k: int(st.patch) for k, st in enumerate(paths.strokes)}
        why = diagnose_unreached(
            points, stroke_of, patch_of, ~reached, np.asarray(best.pose.xyz), screen.reach, limits
        )
        message = (
            f"no base pose reaches {100 * place.min_reach_fraction:g} % of the part "
            f"(mounts tried: {', '.join(place.mounts)}): the best ({where}) reaches "
            f"{100 * share:.2f} % ({by}); {why}"
        )
    ranked = finalists + [
        c for c in sorted(top + refined, key=Candidate.key, reverse=True) if c not in finalists
    ]
    return PlaceResult(
        best=best,
        ranked=ranked[:10],
        reach_m=screen.reach,
        threshold=place.min_reach_fraction,
        message=message,
        found=found,
        points=np.asarray(points),
        stroke_of=np.asarray(stroke_of),
        reached=reached,
        checked_by=by,
        paths=paths,
        seconds=seconds,
        screened=len(cands) + len(refined),
    )


# ---------------------------------------------------------------- outputs


def placed_config(cfg_path: Path, pose: BasePose, note: str) -> str:
    """The user's cell config with the robot's base pose set and its relative paths made
    absolute (the new file lives elsewhere), as YAML text."""
    import yaml

    from stack.options import resolve_config_path as resolve_path
    from stack.scenario import load_yaml

    data = load_yaml(cfg_path)
    base = cfg_path.resolve().parent
    wp = data.get("workpiece") or {}
    if "mesh" in wp:
        wp["mesh"] = resolve_path(str(wp["mesh"]), base)
    stripe = (data.get("paint") or {}).get("stripe") or {}
    if "file" in stripe:
        stripe["file"] = resolve_path(str(stripe["file"]), base)
    robot = data.setdefault("robot", {})
    desc = str(robot.get("description", "paint6"))
    if desc.endswith((".yaml", ".yml")):
        robot["description"] = resolve_path(desc, base)
    robot["base_pose"] = pose.as_dict()
    head = f"# written by `spraystack place {cfg_path}`: {note}\n"
    return head + yaml.safe_dump(data, sort_keys=False)


def plot_reachability(result: PlaceResult, path: Path) -> None:
    """Top view of the part: poses reached / not reached from the best base pose."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from stack.io import save_figure_atomic

    paths = result.paths
    mesh = paths.workpiece.mesh
    on = result.stroke_of >= 0  # stroke poses (air moves are not over the part)
    surf = result.points[on]
    ok = result.reached[on]
    fig, ax = plt.subplots(figsize=(9, 7))
    ax.tripcolor(
        mesh.vertices[:, 0],
        mesh.vertices[:, 1],
        mesh.faces,
        np.zeros(len(mesh.faces)),
        cmap="Greys",
        vmin=0,
        vmax=4,
        edgecolors="none",
    )
    ax.scatter(surf[ok, 0], surf[ok, 1], s=2, c="tab:green", label=f"reached ({ok.sum()})")
    if (~ok).any():
        ax.scatter(
            surf[~ok, 0], surf[~ok, 1], s=5, c="tab:red", label=f"not reached ({(~ok).sum()})"
        )
    b = result.best.pose
    ax.plot(b.xyz[0], b.xyz[1], "k^", ms=10, label=f"robot base ({b.mount})")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(
        f"{paths.workpiece.name}: {100 * ok.mean():.1f} % of stroke poses reached "
        f"({result.checked_by}) from a {b.mount} base at {b.as_dict()['xyz']} m, "
        f"yaw {b.yaw_deg:.0f}°"
    )
    fig.tight_layout()
    save_figure_atomic(path, lambda tmp, fmt: fig.savefig(tmp, format=fmt, dpi=110))
    plt.close(fig)


def write_place_outputs(result: PlaceResult, cfg_path: Path, out: Path) -> dict:
    from stack.io import write_json_atomic, write_text_atomic

    report = result.to_dict()
    note = result.message
    write_text_atomic(out / "cell.yaml", placed_config(cfg_path, result.best.pose, note))
    plot_reachability(result, out / "reachability.png")
    report["files"] = ["cell.yaml", "place.json", "reachability.png"]
    write_json_atomic(out / "place.json", report)
    return report
