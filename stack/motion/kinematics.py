"""Inverse kinematics for a gun path: Drake ``InverseKinematics`` + SNOPT, one pose at a time.

Per gun pose the program is: TCP origin inside a small box around the target point
(expressed in a movable target frame whose z axis is the spray direction), the gun's
spray axis within ``axis_target_deg`` of the target direction (an aim point on the axis in
a small box; ``angle_tol_deg`` only as the fallback; rotation about the spray
axis is free), joint limits, a quadratic cost towards the previous solution, and a trust
region (bounding box around the previous q) so the arm cannot flip configuration
inside a stroke. The program is built once and only its parameters change per pose: the
target frame pose (a ``FixedOffsetFrame`` parameter in the plant context), the cost
coefficients and the trust-region bounds.

Collision: if the model has workpiece/obstacle geometry, every ``collision_check_stride``-th
solution (and every stroke end and air-move pose) is checked with a signed-distance query;
only poses that come closer than ``min_distance_m`` are re-solved with Drake's
``MinimumDistanceLowerBoundConstraint`` (a second program), which keeps the common case fast.

:func:`swept_clearance` checks a timed joint trajectory between the poses too.

No pose is dropped: every pose gets a :class:`PoseStatus` and unsolved poses appear in the
:class:`ReachabilityReport` with the reason and the residual errors.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from stack.motion.options import IKOptions
from stack.motion.robot import IK_TARGET_FRAME, RobotModel
from stack.surface.raster import GunPath

#: distance down the spray axis of the aim point that keeps the axis on target
AIM_POINT_M = 0.1


class PoseStatus(StrEnum):
    """Outcome of the IK for one gun pose."""

    OK = "ok"
    POSITION = "position_error"  # TCP cannot reach the point (out of reach)
    ANGLE = "angle_error"  # point reached but gun axis not within tolerance
    JOINT_LIMIT = "joint_limit"  # residual error with a joint pinned at its limit
    COLLISION = "collision"  # only solutions closer than min_distance_m to the cell
    CONFIG_CHANGE = "configuration_change"  # solvable only by a jump inside a stroke
    SOLVER = "solver_failed"  # solver error without a usable point


@dataclass(frozen=True)
class PoseIssue:
    """One pose that is not usable as is, with the residuals that explain why."""

    index: int
    stroke: int  # -1 = air move
    patch: int  # -1 = air move or unknown
    status: PoseStatus
    position_error_m: float
    angle_error_deg: float
    clearance_m: float  # nan = not evaluated
    limit_joints: tuple[str, ...]  # joints within 1e-3 rad of a position limit
    solver_result: str
    detail: str = ""

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["status"] = self.status.value
        d["limit_joints"] = list(self.limit_joints)
        for k in ("position_error_m", "angle_error_deg", "clearance_m"):
            d[k] = None if not math.isfinite(d[k]) else round(float(d[k]), 6)
        return d


@dataclass(frozen=True)
class StrokeReach:
    """Reachability of one stroke."""

    stroke: int
    patch: int
    poses: int
    failed: int
    configuration_changes: int
    repaired: bool

    @property
    def ok(self) -> bool:
        return self.failed == 0


@dataclass(frozen=True)
class ReachabilityReport:
    """Which poses, strokes and patches cannot be executed as planned, and why."""

    poses: int
    solved: int
    issues: tuple[PoseIssue, ...]
    strokes: tuple[StrokeReach, ...]
    min_clearance_m: float
    seconds: float
    solver_calls: int = 0

    @property
    def success_fraction(self) -> float:
        return self.solved / self.poses if self.poses else 1.0

    @property
    def failed_strokes(self) -> tuple[int, ...]:
        return tuple(s.stroke for s in self.strokes if not s.ok)

    @property
    def failed_patches(self) -> tuple[int, ...]:
        return tuple(sorted({s.patch for s in self.strokes if not s.ok and s.patch >= 0}))

    @property
    def configuration_change_strokes(self) -> tuple[int, ...]:
        return tuple(s.stroke for s in self.strokes if s.configuration_changes)

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for i in self.issues:
            out[i.status.value] = out.get(i.status.value, 0) + 1
        return out

    def summary(self) -> str:
        s = f"IK: {self.solved}/{self.poses} poses solved ({100 * self.success_fraction:.2f} %)"
        if self.issues:
            s += "; " + ", ".join(f"{k}: {v}" for k, v in sorted(self.counts().items()))
            if self.failed_strokes:
                s += f"; strokes with problems: {list(self.failed_strokes)[:20]}"
            if self.failed_patches:
                s += f"; patches: {list(self.failed_patches)}"
        return s

    def to_dict(self, max_issues: int = 200) -> dict:
        return {
            "poses": self.poses,
            "solved": self.solved,
            "success_fraction": self.success_fraction,
            "counts": self.counts(),
            "failed_strokes": list(self.failed_strokes),
            "failed_patches": list(self.failed_patches),
            "configuration_change_strokes": list(self.configuration_change_strokes),
            "min_clearance_m": None
            if not math.isfinite(self.min_clearance_m)
            else self.min_clearance_m,
            "seconds": self.seconds,
            "solver_calls": self.solver_calls,
            "issues": [i.to_dict() for i in self.issues[:max_issues]],
            "issues_left_off": max(0, len(self.issues) - max_issues),
        }


@dataclass
class JointPath:
    """Joint-space solution of a gun path; one row per gun pose, nothing dropped."""

    joint_names: tuple[str, ...]
    q: np.ndarray  # (N, n) rad
    success: np.ndarray  # (N,) bool: usable as is
    status: np.ndarray  # (N,) object array of PoseStatus
    position_error_m: np.ndarray  # (N,)
    angle_error_rad: np.ndarray  # (N,)
    clearance_m: np.ndarray  # (N,) nan where not checked
    stroke_id: np.ndarray  # (N,) copied from the gun path
    report: ReachabilityReport = field(repr=False)

    @property
    def success_fraction(self) -> float:
        return self.report.success_fraction


def _frame_from_z(z: np.ndarray) -> np.ndarray:
    """Rotation matrix whose third column is the unit vector z."""
    z = z / np.linalg.norm(z)
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(ref, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


@dataclass
class _Attempt:
    q: np.ndarray
    pos_err: float
    ang_err: float
    result: str
    ok: bool


class GunPoseIK:
    """Reusable single-pose IK program for one robot model (not thread-safe)."""

    def __init__(self, model: RobotModel, options: IKOptions | None = None):
        from pydrake.multibody.inverse_kinematics import InverseKinematics
        from pydrake.solvers import MathematicalProgramResult, SnoptSolver, SolverOptions

        self.model = model
        self.opt = options or IKOptions()
        plant = model.plant
        self.plant = plant
        self._dctx, self.ctx = model.create_context()
        self.target = plant.GetFrameByName(IK_TARGET_FRAME)
        self.tcp = model.tcp_frame
        self.world = plant.world_frame()
        n = model.num_joints
        margin = min(
            self.opt.joint_limit_margin_rad,
            0.25 * float(np.min(model.position_upper - model.position_lower)),
        )
        self.lower = model.position_lower + margin
        self.upper = model.position_upper - margin
        self.solver_calls = 0
        w = self.opt.cost_weights or (1.0, 1.0, 1.0, 0.3, 0.3, 0.1)[:n] + (0.1,) * max(0, n - 6)
        self.W = np.diag(np.asarray(w, dtype=float))
        self.cos_tol = math.cos(math.radians(self.opt.angle_tol_deg))
        self.solver = SnoptSolver()
        if not self.solver.available() or not self.solver.enabled():
            from pydrake.solvers import IpoptSolver

            self.solver = IpoptSolver()
        self.solver_options = SolverOptions()
        sid = self.solver.solver_id()
        if sid == SnoptSolver.id():
            self.solver_options.SetOption(
                sid, "Major optimality tolerance", self.opt.major_optimality_tol
            )
            self.solver_options.SetOption(
                sid, "Major feasibility tolerance", self.opt.major_feasibility_tol
            )
        self._result = MathematicalProgramResult()
        self._progs = {}
        self._ik_cls = InverseKinematics
        self._progs[False, True] = self._build(collision=False, tight=True)
        self.collision_enabled = (
            self.opt.min_distance_m is not None and model.has_collision_environment
        )

    def _build(self, collision: bool, tight: bool):
        ik = self._ik_cls(self.plant, self.ctx)
        angle_deg = self.opt.angle_tol_deg
        if tight:
            angle_deg = min(angle_deg, self.opt.axis_target_deg)
        tol = self.opt.position_tol_m
        ik.AddPositionConstraint(
            self.tcp, np.zeros(3), self.target, -tol * np.ones(3), tol * np.ones(3)
        )
        ik.AddAngleBetweenVectorsConstraint(
            self.target,
            np.array([0.0, 0.0, 1.0]),
            self.tcp,
            self.model.spray_axis,
            0.0,
            math.radians(angle_deg),
        )
        if tight:
            # the aim point one standoff-like length down the spray axis, in a small box on
            # the target axis: a well-posed stand-in for "tilt ~ 0" (an angle bound at 0 has
            # no gradient there, and a cost on the angle leaves the solutions jittering)
            reach = AIM_POINT_M
            half = reach * math.tan(math.radians(angle_deg))
            ik.AddPositionConstraint(
                self.tcp,
                reach * np.asarray(self.model.spray_axis, float),
                self.target,
                np.array([-half, -half, 0.0]),
                np.array([half, half, 2.0 * reach]),
            )
        if collision:
            ik.AddMinimumDistanceLowerBoundConstraint(
                self.opt.min_distance_m, self.opt.influence_distance_m
            )
        prog = ik.get_mutable_prog()
        q = ik.q()
        cost = prog.AddQuadraticErrorCost(self.W, self.model.home, q)
        box = prog.AddBoundingBoxConstraint(self.lower, self.upper, q)
        return prog, q, cost.evaluator(), box.evaluator()

    def set_target(self, point: np.ndarray, axis: np.ndarray) -> None:
        from pydrake.math import RigidTransform, RotationMatrix

        X = RigidTransform(
            RotationMatrix(_frame_from_z(np.asarray(axis, float))), np.asarray(point, float)
        )
        self.target.SetPoseInParentFrame(self.ctx, X)
        self._point = np.asarray(point, float)
        self._axis = np.asarray(axis, float) / np.linalg.norm(axis)

    def errors(self, q: np.ndarray) -> tuple[float, float]:
        """(position error m, angle error rad) of q against the current target."""
        self.plant.SetPositions(self.ctx, q)
        X = self.plant.CalcRelativeTransform(self.ctx, self.world, self.tcp)
        p_err = float(np.linalg.norm(X.translation() - self._point))
        a = X.rotation().matrix() @ self.model.spray_axis
        ang = float(math.acos(max(-1.0, min(1.0, float(a @ self._axis)))))
        return p_err, ang

    def solve(self, seed: np.ndarray, trust: float | None, collision: bool = False) -> _Attempt:
        """Solve for the current target from ``seed``; ``trust`` = box half-width or None.

        The axis is first held within ``axis_target_deg``; only if that fails is the full
        ``angle_tol_deg`` allowed."""
        attempt = self._solve(seed, trust, collision, tight=True)
        if attempt.ok or self.opt.axis_target_deg >= self.opt.angle_tol_deg:
            return attempt
        return self._solve(seed, trust, collision, tight=False)

    def _solve(self, seed: np.ndarray, trust: float | None, collision: bool, tight: bool):
        key = (collision, tight)
        if key not in self._progs:
            self._progs[key] = self._build(collision=collision, tight=tight)
        prog, qv, cost, box = self._progs[key]
        ref = np.clip(seed, self.lower, self.upper)
        W = self.W
        cost.UpdateCoefficients(2.0 * W, -2.0 * W @ ref, float(ref @ W @ ref))
        if trust is None:
            box.set_bounds(self.lower, self.upper)
        else:
            box.set_bounds(np.maximum(self.lower, ref - trust), np.minimum(self.upper, ref + trust))
        self.solver_calls += 1
        try:
            self.solver.Solve(prog, ref, self.solver_options, self._result)
        except RuntimeError as exc:  # pragma: no cover - solver crash
            return _Attempt(ref, math.inf, math.inf, f"exception: {exc}", False)
        q = np.clip(self._result.GetSolution(qv), self.lower, self.upper)
        p_err, ang = self.errors(q)
        ok = (
            p_err <= self.opt.position_tol_m * math.sqrt(3) * 1.01 + 1e-7
            and ang <= math.radians(self.opt.angle_tol_deg) * 1.01 + 1e-6
        )
        if ok and trust is not None:
            ok = bool(np.all(np.abs(q - ref) <= trust + 1e-6))
        return _Attempt(q, p_err, ang, self._result.get_solution_result().name, ok)

    def clearance(self, q: np.ndarray) -> tuple[float, tuple[str, str] | None]:
        reach = max(0.3, self.opt.min_distance_m + self.opt.influence_distance_m)
        return self.model.clearance(q, self.ctx, reach)


class _Solver:
    """Sequential solve of a whole gun path with restarts and stroke repair."""

    def __init__(self, model: RobotModel, path: GunPath, options: IKOptions, seed_q):
        self.m = model
        self.path = path
        self.opt = options
        self.ik = GunPoseIK(model, options)
        self.rng = np.random.default_rng(options.seed)
        n_poses = len(path.points)
        n = model.num_joints
        self.q = np.zeros((n_poses, n))
        self.status = np.full(n_poses, PoseStatus.SOLVER, dtype=object)
        self.perr = np.full(n_poses, math.inf)
        self.aerr = np.full(n_poses, math.inf)
        self.clear = np.full(n_poses, math.nan)
        self.result = [""] * n_poses
        self.pair = [None] * n_poses
        self.sid = np.asarray(path.stroke_id, dtype=int)
        self.seed_q = model.home if seed_q is None else np.asarray(seed_q, float)

    def in_stroke_step(self, k: int, prev: int) -> bool:
        """True if k continues the stroke of pose ``prev`` (trust region applies)."""
        return self.sid[k] >= 0 and self.sid[prev] == self.sid[k]

    def needs_check(self, k: int) -> bool:
        if not self.ik.collision_enabled:
            return False
        s = self.sid[k]
        n = len(self.sid)
        if s < 0 or k == 0 or k == n - 1 or self.sid[k - 1] != s or self.sid[k + 1] != s:
            return True
        return k % max(1, self.opt.collision_check_stride) == 0

    def solve_pose(self, k: int, prev_q: np.ndarray | None, prev_k: int | None) -> None:
        """Solve pose k continuing from (prev_k, prev_q); fills the result arrays."""
        ik, opt = self.ik, self.opt
        ik.set_target(self.path.points[k], self.path.axes[k])
        continuing = prev_k is not None and self.in_stroke_step(k, prev_k)
        if prev_q is None:
            seed, trust = self.seed_q, None
        else:
            steps = abs(k - prev_k) if prev_k is not None else 1
            base = opt.trust_region_rad if continuing else opt.air_trust_region_rad
            seed, trust = prev_q, base * max(1, steps)
        attempts = [ik.solve(seed, trust)]
        if not attempts[-1].ok and trust is not None:
            attempts.append(ik.solve(seed, None))
        if not attempts[-1].ok:
            attempts.append(ik.solve(self.seed_q, None))
        # random restarts, but not again and again along a run of unreachable poses
        n_restarts = (
            0
            if attempts[-1].ok
            or (
                k > 0
                and self.status[k - 1]
                in (PoseStatus.POSITION, PoseStatus.ANGLE, PoseStatus.JOINT_LIMIT)
            )
            else opt.restarts
        )
        for _ in range(n_restarts):
            attempts.append(ik.solve(self.rng.uniform(ik.lower, ik.upper), None))
            if attempts[-1].ok:
                break
        good = [a for a in attempts if a.ok]
        best = good[0] if good else min(attempts, key=lambda a: a.pos_err + 0.1 * a.ang_err)
        status = PoseStatus.OK
        if good and continuing and len(attempts) > 1:
            if np.max(np.abs(best.q - prev_q)) > opt.config_change_rad:
                status = PoseStatus.CONFIG_CHANGE
        if good and self.needs_check(k):
            d, pair = ik.clearance(best.q)
            if d < opt.min_distance_m:
                a = ik.solve(best.q, trust, collision=True)
                if not a.ok and trust is not None:
                    a = ik.solve(best.q, None, collision=True)
                if a.ok:
                    d2, pair2 = ik.clearance(a.q)
                    if d2 >= opt.min_distance_m - 1e-4:
                        best, d, pair = a, d2, pair2
                        if continuing and np.max(np.abs(a.q - prev_q)) > opt.config_change_rad:
                            status = PoseStatus.CONFIG_CHANGE
                if d < opt.min_distance_m - 1e-4:
                    status = PoseStatus.COLLISION
            self.clear[k] = d
            self.pair[k] = pair
        if not good:
            tol_p = opt.position_tol_m * math.sqrt(3) * 1.01 + 1e-7
            at_limit = self._limit_joints(best.q)
            if best.result.startswith("exception"):
                status = PoseStatus.SOLVER
            elif at_limit and (
                best.pos_err > tol_p or best.ang_err > math.radians(opt.angle_tol_deg) * 1.01
            ):
                status = PoseStatus.JOINT_LIMIT
            elif best.pos_err > tol_p:
                status = PoseStatus.POSITION
            else:
                status = PoseStatus.ANGLE
        self.q[k] = best.q
        self.status[k] = status
        self.perr[k] = best.pos_err
        self.aerr[k] = best.ang_err
        self.result[k] = best.result

    def _limit_joints(self, q: np.ndarray) -> tuple[str, ...]:
        near = (q - self.ik.lower < 1e-3) | (self.ik.upper - q < 1e-3)
        return tuple(nm for nm, f in zip(self.m.joint_names, near, strict=True) if f)

    def run_range(self, order: list[int], prev_k: int | None) -> None:
        prev_q = None if prev_k is None else self.q[prev_k]
        for k in order:
            self.solve_pose(k, prev_q, prev_k)
            if self.status[k] in (PoseStatus.OK, PoseStatus.COLLISION):
                prev_q, prev_k = self.q[k], k
            elif self.status[k] == PoseStatus.CONFIG_CHANGE:
                prev_q, prev_k = self.q[k], k  # follow the new branch

    def snapshot(self, idx: np.ndarray):
        return (
            self.q[idx].copy(),
            self.status[idx].copy(),
            self.perr[idx].copy(),
            self.aerr[idx].copy(),
            self.clear[idx].copy(),
            [self.result[i] for i in idx],
            [self.pair[i] for i in idx],
        )

    def restore(self, idx: np.ndarray, snap) -> None:
        q, st, pe, ae, cl, res, pair = snap
        self.q[idx], self.status[idx], self.perr[idx], self.aerr[idx], self.clear[idx] = (
            q,
            st,
            pe,
            ae,
            cl,
        )
        for j, i in enumerate(idx):
            self.result[i], self.pair[i] = res[j], pair[j]

    def repair_stroke(self, idx: np.ndarray) -> bool:
        """Re-solve a stroke outward from a free solution at its first bad pose."""
        bad = [i for i in idx if self.status[i] != PoseStatus.OK]
        if not bad:
            return False
        j = int(bad[0])
        before = self.snapshot(idx)
        n_bad_before = len(bad)
        self.ik.set_target(self.path.points[j], self.path.axes[j])
        anchor = None
        for seed in [self.q[j], self.seed_q] + [
            self.rng.uniform(self.ik.lower, self.ik.upper) for _ in range(self.opt.restarts)
        ]:
            a = self.ik.solve(seed, None)
            if a.ok:
                anchor = a
                break
        if anchor is None:
            return False
        self.solve_pose(j, anchor.q, None)  # full treatment (clearance) from the anchor
        if self.status[j] != PoseStatus.OK:
            self.restore(idx, before)
            return False
        pos = int(np.searchsorted(idx, j))
        self.run_range([int(i) for i in idx[pos + 1 :]], j)
        self.run_range([int(i) for i in idx[:pos][::-1]], j)
        n_bad_after = sum(1 for i in idx if self.status[i] != PoseStatus.OK)
        if n_bad_after < n_bad_before:
            return True
        self.restore(idx, before)
        return False


def _runs(stroke_id: np.ndarray) -> list[tuple[int, int, int]]:
    """(start, stop, stroke) runs of equal stroke id; stroke -1 = air move."""
    out = []
    start = 0
    for i in range(1, len(stroke_id) + 1):
        if i == len(stroke_id) or stroke_id[i] != stroke_id[start]:
            out.append((start, i, int(stroke_id[start])))
            start = i
    return out


def solve_gun_path(
    model: RobotModel,
    path: GunPath,
    options: IKOptions | None = None,
    seed_q: np.ndarray | None = None,
    progress: bool = False,
) -> JointPath:
    """Joint positions for every pose of ``path`` (in order), seeded from ``seed_q``
    (default: the robot's home) for the first pose and from the previous solution after.

    Strokes that contain failed or flipped poses are re-solved outward from a free
    solution at their first bad pose (``repair_strokes``); the air move that follows is
    re-solved from the repaired stroke end. Nothing is dropped: see ``JointPath.report``.
    """
    opt = options or IKOptions()
    t0 = time.perf_counter()
    pts = np.asarray(path.points, float)
    n_poses = len(pts)
    if n_poses == 0:
        raise ValueError("empty gun path")
    s = _Solver(model, path, opt, seed_q)
    runs = _runs(s.sid)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_poses, desc="IK", unit="pose", leave=False)
    prev_k: int | None = None
    repaired: set[int] = set()
    for r, (a, b, sid) in enumerate(runs):
        s.run_range(list(range(a, b)), prev_k)
        if sid >= 0 and opt.repair_strokes:
            idx = np.arange(a, b)
            if s.repair_stroke(idx):
                repaired.add(sid)
        good = [i for i in range(a, b) if s.status[i] == PoseStatus.OK]
        if good:
            prev_k = good[-1]
        elif r == 0:
            prev_k = None
        if bar is not None:
            bar.update(b - a)
    if bar is not None:
        bar.close()
    success = np.array([st == PoseStatus.OK for st in s.status])
    patches = {}
    for i, st in enumerate(path.strokes):
        patches[i] = int(st.patch)
    issues = []
    for i in np.nonzero(~success)[0]:
        st = int(s.sid[i])
        detail = ""
        if s.pair[i] is not None and s.status[i] == PoseStatus.COLLISION:
            detail = f"closest pair {s.pair[i][0]} - {s.pair[i][1]}"
        issues.append(
            PoseIssue(
                index=int(i),
                stroke=st,
                patch=patches.get(st, -1),
                status=s.status[i],
                position_error_m=float(s.perr[i]),
                angle_error_deg=math.degrees(s.aerr[i]),
                clearance_m=float(s.clear[i]),
                limit_joints=s._limit_joints(s.q[i]),
                solver_result=s.result[i],
                detail=detail,
            )
        )
    strokes = []
    for a, b, sid in runs:
        if sid < 0:
            continue
        st_slice = s.status[a:b]
        strokes.append(
            StrokeReach(
                stroke=sid,
                patch=patches.get(sid, -1),
                poses=b - a,
                failed=int(sum(1 for x in st_slice if x != PoseStatus.OK)),
                configuration_changes=int(
                    sum(1 for x in st_slice if x == PoseStatus.CONFIG_CHANGE)
                ),
                repaired=sid in repaired,
            )
        )
    finite = s.clear[np.isfinite(s.clear)]
    seconds = time.perf_counter() - t0
    report = ReachabilityReport(
        poses=n_poses,
        solved=int(success.sum()),
        issues=tuple(issues),
        strokes=tuple(strokes),
        min_clearance_m=float(finite.min()) if finite.size else math.inf,
        seconds=seconds,
        solver_calls=s.ik.solver_calls,
    )
    return JointPath(
        joint_names=model.joint_names,
        q=s.q,
        success=success,
        status=s.status,
        position_error_m=s.perr,
        angle_error_rad=s.aerr,
        clearance_m=s.clear,
        stroke_id=s.sid.copy(),
        report=report,
    )


@dataclass(frozen=True)
class SweptClearance:
    """Smallest clearance between the robot (and gun) and the part/obstacles along a joint
    trajectory, checked between the IK poses as well as at them."""

    min_clearance_m: float  # inf: nothing came within ``max_distance_m``
    time_s: float  # where the minimum is (nan if none)
    pair: tuple[str, str] | None  # the two bodies at the minimum
    checked_configurations: int
    max_distance_m: float

    def to_dict(self) -> dict:
        finite = math.isfinite(self.min_clearance_m)
        return {
            "min_clearance_m": self.min_clearance_m if finite else None,
            "time_s": self.time_s if finite else None,
            "pair": list(self.pair) if self.pair else None,
            "checked_configurations": self.checked_configurations,
            "max_distance_m": self.max_distance_m,
        }


def swept_clearance(
    model: RobotModel,
    time_s: np.ndarray,
    q: np.ndarray,
    max_joint_step_rad: float = 0.002,
    max_distance_m: float = 0.1,
    required_m: float = 0.0,
) -> SweptClearance:
    """Signed-distance query at every trajectory sample, and at linearly interpolated
    configurations wherever consecutive samples are more than ``max_joint_step_rad`` apart
    in any joint (0.002 rad is 4 mm of sweep at 2 m reach), so a joint curve that dips
    into the part between two collision-free IK poses is found.

    ``required_m``: the clearance the caller will demand; the query reaches at least twice
    that, so a minimum beyond ``max_distance_m`` is not reported as "nothing near"."""
    max_distance_m = max(max_distance_m, 2 * required_m)
    time_s = np.asarray(time_s, float)
    q = np.asarray(q, float)
    steps = np.abs(np.diff(q, axis=0)).max(axis=1) if len(q) > 1 else np.zeros(0)
    sub = np.maximum(1, np.ceil(steps / max_joint_step_rad).astype(int))
    # configuration k of interval i: q[i] + (k / sub[i]) (q[i+1] - q[i]), k = 0..sub[i]-1
    interval = np.repeat(np.arange(len(steps)), sub)
    frac = np.arange(len(interval)) - np.repeat(np.cumsum(sub) - sub, sub)
    frac = frac / np.repeat(sub, sub)
    qs = np.vstack([q[interval] + frac[:, None] * (q[interval + 1] - q[interval]), q[-1:]])
    ts = np.concatenate(
        [time_s[interval] + frac * (time_s[interval + 1] - time_s[interval]), time_s[-1:]]
    )
    _, ctx = model.create_context()
    best, best_t, best_pair = math.inf, math.nan, None
    for qk, tk in zip(qs, ts, strict=True):
        d, pair = model.clearance(qk, ctx, max_distance_m)
        if d < best:
            best, best_t, best_pair = d, float(tk), pair
    return SweptClearance(float(best), best_t, best_pair, len(qs), max_distance_m)
