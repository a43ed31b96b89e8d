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
#: largest joint step of one Gauss-Newton iteration (GunPoseIK.newton)
_NEWTON_STEP_RAD = 0.2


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


def _cross(a, b) -> np.ndarray:
    """a x b for two 3-vectors (np.cross costs ~20x more on single vectors)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _frame_from_z(z: np.ndarray) -> np.ndarray:
    """Rotation matrix whose third column is the unit vector z."""
    z = z / math.sqrt(z @ z)
    ref = (1.0, 0.0, 0.0) if abs(z[0]) < 0.9 else (0.0, 1.0, 0.0)
    x = _cross(ref, z)
    x /= math.sqrt(x @ x)
    return np.column_stack([x, _cross(z, x), z])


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
        self.newton_solves = 0
        self._w_inv = 1.0 / np.diag(self.W)
        from pydrake.math import RotationMatrix
        from pydrake.multibody.tree import JacobianWrtVariable

        self._kq, self._zero3, self._rotation_cls = (
            JacobianWrtVariable.kQDot,
            np.zeros(3),
            RotationMatrix,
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
        self._across = X.rotation().matrix()[:, :2]  # two directions normal to the axis

    def errors(self, q: np.ndarray) -> tuple[float, float]:
        """(position error m, angle error rad) of q against the current target."""
        self.plant.SetPositions(self.ctx, q)
        X = self.plant.CalcRelativeTransform(self.ctx, self.world, self.tcp)
        p_err = float(np.linalg.norm(X.translation() - self._point))
        a = X.rotation().matrix() @ self.model.spray_axis
        ang = float(math.acos(max(-1.0, min(1.0, float(a @ self._axis)))))
        return p_err, ang

    def solve(
        self, seed: np.ndarray, trust: float | None, collision: bool = False, guess=None
    ) -> _Attempt:
        """Solve for the current target from ``seed``; ``trust`` = box half-width or None.

        The axis is first held within ``axis_target_deg``; only if that fails is the full
        ``angle_tol_deg`` allowed. A continuation step (``trust`` given, no collision
        constraint) first tries :meth:`newton`, SNOPT deciding whenever it does not converge
        inside the limits and the trust region."""
        if trust is not None and not collision and self.opt.newton_continuation:
            attempt = self.newton(seed, trust, guess=guess)
            if attempt is not None:
                return attempt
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

    def newton(
        self,
        seed: np.ndarray,
        trust: float | None,
        iterations: int = 8,
        guess: np.ndarray | None = None,
    ) -> _Attempt | None:
        """Gauss-Newton from ``seed`` onto the exact target (TCP on the point, spray axis on
        the target axis), each step the least-norm one in the metric of the IK cost, so the
        free rotation about the spray axis moves as little as it can, as the SNOPT program's
        cost towards the seed asks. Far cheaper than SNOPT for the small steps along a
        stroke; None when it does not converge inside the joint limits and ``trust``.
        ``guess``: where to start (e.g. extrapolated along the stroke), the trust region and
        the metric staying about ``seed``."""
        plant, ctx, w, tcp = self.plant, self.ctx, self.world, self.tcp
        lower, upper, axis, w_inv = self.lower, self.upper, self.model.spray_axis, self._w_inv
        ref = np.clip(np.asarray(seed, float), lower, upper)
        q = ref if guess is None else np.clip(np.asarray(guess, float), lower, upper)
        rows = self._across
        damp = 1e-9 * np.eye(5)
        for _ in range(iterations):
            plant.SetPositions(ctx, q)
            X = plant.CalcRelativeTransform(ctx, w, tcp)
            R = X.rotation().matrix()
            e_p = self._point - X.translation()
            a = R @ axis
            e_w = _cross(a, self._axis)
            if e_p @ e_p < 1e-14 and e_w @ e_w < 1e-12:
                break
            J = plant.CalcJacobianSpatialVelocity(ctx, self._kq, tcp, self._zero3, w, w)
            A = np.vstack([J[3:], rows.T @ J[:3]])
            AW = A * w_inv
            try:
                y = np.linalg.solve(AW @ A.T + damp, np.concatenate([e_p, rows.T @ e_w]))
            except np.linalg.LinAlgError:
                return None
            step = w_inv * (A.T @ y)
            big = float(np.abs(step).max())
            if big > _NEWTON_STEP_RAD:  # near a singular wrist: short steps, or it flings
                step *= _NEWTON_STEP_RAD / big
            q = q + step
            if (q < lower).any() or (q > upper).any():
                return None
        else:
            return None
        if trust is not None and (np.abs(q - ref) > trust).any():
            return None
        p_err = math.sqrt(e_p @ e_p)
        ang = math.acos(max(-1.0, min(1.0, float(a @ self._axis))))
        if p_err > 1e-5 or ang > max(1e-5, math.radians(self.opt.axis_target_deg)):
            return None
        self.newton_solves += 1
        return _Attempt(q, p_err, ang, "newton", True)

    def solve_pose(self, seed: np.ndarray, rotation: np.ndarray, iterations: int = 60):
        """The whole TCP pose (the current target point, orientation ``rotation`` in the cell
        frame) by damped least squares (Levenberg-Marquardt: the damping grows while a step
        makes the error worse, so a singular wrist does not fling the joints). None if it
        does not converge inside the joint limits."""
        plant, ctx, w, tcp = self.plant, self.ctx, self.world, self.tcp

        def error(q):
            plant.SetPositions(ctx, q)
            X = plant.CalcRelativeTransform(ctx, w, tcp)
            aa = self._rotation_cls(rotation @ X.rotation().matrix().T).ToAngleAxis()
            return np.concatenate([self._point - X.translation(), aa.axis() * aa.angle()])

        q = np.clip(np.asarray(seed, float), self.lower, self.upper)
        e, lam = error(q), 1e-3
        for _ in range(iterations):
            if e @ e < 1e-14:
                break
            plant.SetPositions(ctx, q)
            J = plant.CalcJacobianSpatialVelocity(ctx, self._kq, tcp, self._zero3, w, w)
            A = np.vstack([J[3:], J[:3]])
            AW = A * self._w_inv
            step = self._w_inv * (A.T @ np.linalg.solve(AW @ A.T + lam * np.eye(6), e))
            big = float(np.abs(step).max())
            if big > _NEWTON_STEP_RAD:
                step *= _NEWTON_STEP_RAD / big
            trial = np.clip(q + step, self.lower, self.upper)
            e_trial = error(trial)
            if e_trial @ e_trial < e @ e:
                q, e, lam = trial, e_trial, max(lam / 3, 1e-9)
            else:
                lam *= 5
                if lam > 1e3:
                    return None
        else:
            return None
        p_err, ang = self.errors(q)
        return _Attempt(q, p_err, ang, "pose", True)

    def clearance(self, q: np.ndarray) -> tuple[float, tuple[str, str] | None]:
        # the query's cost grows with its reach (about 5x from 0.1 to 0.3 m on the demo hood)
        reach = max(0.1, self.opt.min_distance_m + self.opt.influence_distance_m)
        return self.model.clearance(q, self.ctx, reach)

    @classmethod
    def shared(cls, model: RobotModel, options: IKOptions) -> GunPoseIK:
        """One program per model and options for a whole plan (building one costs a Drake
        context and two IK programs, ~0.3 s)."""
        key = (id(model), options.model_dump_json())
        ik = _SHARED.get(key)
        if ik is None or ik.model is not model:
            if len(_SHARED) > 8:
                _SHARED.clear()
            ik = _SHARED[key] = cls(model, options)
        return ik


_SHARED: dict = {}


class _Solver:
    """Sequential solve of a whole gun path with restarts and stroke repair."""

    def __init__(self, model: RobotModel, path: GunPath, options: IKOptions, seed_q):
        self.m = model
        self.path = path
        self.opt = options
        self.ik = GunPoseIK.shared(model, options)
        self.calls0 = self.ik.solver_calls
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
        guess = None
        if continuing and steps == 1 and prev_k > 0 and self.in_stroke_step(prev_k, prev_k - 1):
            guess = 2.0 * prev_q - self.q[prev_k - 1]  # the step before, once more
        attempts = [ik.solve(seed, trust, guess=guess)]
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
    if len(path.points) == 0:
        raise ValueError("empty gun path")
    s = _Solver(model, path, opt, seed_q)
    runs = _runs(s.sid)
    bar = _progress_bar(progress, len(path.points))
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
    return _joint_path(s, path, runs, repaired, s.ik.solver_calls - s.calls0, t0)


def _progress_bar(progress: bool, total: int):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc="IK", unit="pose", leave=False)


def _joint_path(s: _Solver, path: GunPath, runs, repaired, solver_calls: int, t0: float):
    """The solver's arrays as a JointPath with its reachability report."""
    model = s.m
    success = np.array([st == PoseStatus.OK for st in s.status])
    patches = {i: int(st.patch) for i, st in enumerate(path.strokes)}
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
    report = ReachabilityReport(
        poses=len(s.sid),
        solved=int(success.sum()),
        issues=tuple(issues),
        strokes=tuple(strokes),
        min_clearance_m=float(finite.min()) if finite.size else math.inf,
        seconds=time.perf_counter() - t0,
        solver_calls=solver_calls,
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


# -- one IK pass for every tour order (issue 22) ------------------------------------------
def stroke_path(strokes, visits) -> GunPath:
    """The strokes alone, in ``visits`` order [(stroke, reversed)], no air moves between:
    what :func:`solve_strokes` solves."""
    P, A, S, V, Sp = [], [], [], [], []
    for k, rev in visits:
        st = strokes[k].reversed() if rev else strokes[k]
        P.append(st.points)
        A.append(st.axes)
        S.append(np.full(len(st.points), k))
        V.append(np.asarray(st.valve_on, bool))
        Sp.append(np.asarray(st.speed_m_s, float))
    return GunPath(
        np.vstack(P), np.vstack(A), np.concatenate(S).astype(np.int64), np.concatenate(V),
        np.concatenate(Sp), list(strokes),
    )  # fmt: skip


@dataclass
class StrokeSolution:
    """The joint solution of one stroke's poses, in the stroke's own pose order."""

    q: np.ndarray  # (N, n)
    status: np.ndarray  # (N,) PoseStatus
    position_error_m: np.ndarray
    angle_error_rad: np.ndarray
    clearance_m: np.ndarray
    result: list[str]
    pair: list
    repaired: bool = False
    replanned: str = ""  # what was changed to hold the gun speed ("roll +30 deg", ...)

    @classmethod
    def of(cls, jp: JointPath, idx, result=None, pair=None, repaired=False, replanned=""):
        """Poses ``idx`` of ``jp`` (with the solver's result texts and closest pairs)."""
        result = result or ["ok"] * len(jp.q)
        pair = pair or [None] * len(jp.q)
        return cls(
            jp.q[idx].copy(), jp.status[idx].copy(), jp.position_error_m[idx].copy(),
            jp.angle_error_rad[idx].copy(), jp.clearance_m[idx].copy(),
            [result[i] for i in idx], [pair[i] for i in idx], repaired, replanned,
        )  # fmt: skip

    @property
    def ok(self) -> bool:
        return all(st == PoseStatus.OK for st in self.status)


@dataclass
class StrokeSolutions:
    """Every stroke solved once and shared by every tour order and by both directions of a
    stroke (a reversed stroke runs the same configurations backwards); only the air moves
    between strokes are solved per order (:func:`solve_tour`)."""

    strokes: list
    solutions: list[StrokeSolution]
    report: ReachabilityReport  # of the stroke poses as first solved
    seconds: float = 0.0
    joint_path: JointPath | None = None  # the stroke poses as solved (for diagnostics)
    path: GunPath | None = None

    def end_configs(self) -> np.ndarray:
        """(2k, n): start and end configuration of every stroke (vertex order of
        :func:`stack.ttoi.stroke_instance`)."""
        return np.array([q for s in self.solutions for q in (s.q[0], s.q[-1])])


def solve_strokes(
    model: RobotModel,
    strokes,
    visits,
    options: IKOptions | None = None,
    seed_q: np.ndarray | None = None,
    progress: bool = False,
) -> StrokeSolutions:
    """The one IK pass over the stroke poses: strokes solved in ``visits`` order
    [(stroke, reversed)] (the first from ``seed_q``, each next seeded from its neighbour's
    end, repaired as :func:`solve_gun_path` does), stored in their own direction."""
    t0 = time.perf_counter()
    opt = options or IKOptions()
    path = stroke_path(strokes, visits)
    s = _Solver(model, path, opt, seed_q)
    runs = _runs(s.sid)
    bar = _progress_bar(progress, len(path.points))
    repaired: set[int] = set()
    prev_k = None
    for a, b, sid in runs:
        s.run_range(list(range(a, b)), prev_k)
        if opt.repair_strokes and s.repair_stroke(np.arange(a, b)):
            repaired.add(sid)
        good = [i for i in range(a, b) if s.status[i] == PoseStatus.OK]
        prev_k = good[-1] if good else prev_k
        if bar is not None:
            bar.update(b - a)
    if bar is not None:
        bar.close()
    jp = _joint_path(s, path, runs, repaired, s.ik.solver_calls - s.calls0, t0)
    sols: list[StrokeSolution | None] = [None] * len(strokes)
    for (a, b, sid), (_, rev) in zip(runs, visits, strict=True):
        idx = np.arange(a, b)[::-1] if rev else np.arange(a, b)
        sols[sid] = StrokeSolution.of(jp, idx, s.result, s.pair, sid in repaired)
    return StrokeSolutions(list(strokes), sols, jp.report, time.perf_counter() - t0, jp, path)


def _stroke_direction(path: GunPath, a: int, b: int, stroke) -> bool:
    """True if poses a..b-1 of ``path`` run ``stroke`` backwards."""
    pts = np.asarray(path.points[a:b], float)
    if len(pts) != len(stroke.points):
        raise ValueError("a stroke of the gun path does not match its solved poses")
    if np.allclose(pts, stroke.points, atol=1e-9):
        return False
    if np.allclose(pts, stroke.points[::-1], atol=1e-9):
        return True
    raise ValueError("a stroke of the gun path does not match its solved poses")


def solve_tour(
    model: RobotModel,
    path: GunPath,
    solved: StrokeSolutions,
    options: IKOptions | None = None,
    seed_q: np.ndarray | None = None,
) -> JointPath:
    """The joint path of one tour order: stroke poses from ``solved`` (backwards where the
    tour reverses a stroke), the air moves between them solved here, each pose seeded on
    the straight joint-space line between the two stroke ends it joins (so the arm leaves
    one stroke and enters the next in the configurations they were solved in)."""
    t0 = time.perf_counter()
    opt = options or IKOptions()
    s = _Solver(model, path, opt, seed_q)
    runs = _runs(s.sid)
    repaired = set()
    for a, b, sid in runs:
        if sid < 0:
            continue
        sol = solved.solutions[sid]
        idx = np.arange(len(sol.q))
        if _stroke_direction(path, a, b, solved.strokes[sid]):
            idx = idx[::-1]
        s.q[a:b], s.status[a:b] = sol.q[idx], sol.status[idx]
        s.perr[a:b], s.aerr[a:b], s.clear[a:b] = (
            sol.position_error_m[idx], sol.angle_error_rad[idx], sol.clearance_m[idx],
        )  # fmt: skip
        for j, i in enumerate(idx):
            s.result[a + j], s.pair[a + j] = sol.result[i], sol.pair[i]
        if sol.repaired:
            repaired.add(sid)
    n = len(path.points)
    pts = np.asarray(path.points, float)
    for a, b, sid in runs:
        if sid >= 0:
            continue
        left = a - 1 if a > 0 else None
        right = b if b < n else None
        lo, hi = a, b
        if left is None and right is None:
            s.run_range(list(range(a, b)), None)
            continue
        if left is None:  # the program starts here (home): from the seed
            s.solve_pose(a, None, None)
            left, lo = a, a + 1
        elif right is None:  # it ends here (home): from the last stroke's end
            s.solve_pose(b - 1, s.q[left], None)
            right, hi = b - 1, b - 1
        if hi <= lo:
            continue
        d = np.concatenate(
            [[0.0], np.cumsum(np.linalg.norm(np.diff(pts[left : right + 1], axis=0), axis=1))]
        )
        frac = d / d[-1] if d[-1] > 0 else np.linspace(0.0, 1.0, len(d))
        q0, q1 = s.q[left], s.q[right]
        for k in range(lo, hi):
            f = frac[k - left]
            s.solve_pose(k, (1.0 - f) * q0 + f * q1, None)
            if s.status[k] != PoseStatus.OK and s.status[k - 1] == PoseStatus.OK:
                s.solve_pose(k, s.q[k - 1], k - 1)  # the line crossed the part: follow on
        for k in range(hi - 1, lo - 1, -1):  # and what is still unsolved from the far end
            if s.status[k] != PoseStatus.OK and k + 1 < n and s.status[k + 1] == PoseStatus.OK:
                s.solve_pose(k, s.q[k + 1], k + 1)
    return _joint_path(s, path, runs, repaired, s.ik.solver_calls - s.calls0, t0)


def stroke_alternatives(model: RobotModel, stroke, current: StrokeSolution, options: IKOptions):
    """Other solutions of one stroke, for a stroke whose gun speed the joints cannot hold:
    yields (label, StrokeSolution) for the gun rolled about its spray axis at the first pose
    by each of ``options.replan_roll_deg`` and for the other wrist branch (joints 4 and 6
    turned half a turn, joint 5 mirrored, where that is the same TCP pose), each then
    followed along the stroke as usual. Only solutions with every pose solved."""
    ik = GunPoseIK.shared(model, options)
    q0 = current.q[0]
    ik.set_target(stroke.points[0], stroke.axes[0])
    R0 = model.fk(q0).rotation().matrix()
    axis = np.asarray(stroke.axes[0], float) / np.linalg.norm(stroke.axes[0])
    seeds = []
    for deg in options.replan_roll_deg:
        R = _axis_angle(axis, math.radians(deg)) @ R0
        a = ik.solve_pose(q0, R)
        if a is not None:
            seeds.append((f"roll {deg:+g} deg", a.q))
    if model.num_joints == 6:
        flip = q0 + np.array([0.0, 0.0, 0.0, math.pi, 0.0, math.pi])
        flip[4] = -q0[4]
        for k in (3, 5):  # bring the half turn inside the limits
            if flip[k] > ik.upper[k]:
                flip[k] -= 2 * math.pi
        if np.all(flip >= ik.lower) and np.all(flip <= ik.upper):
            p, ang = ik.errors(flip)
            if p < 1e-6 and ang < 1e-6:
                seeds.append(("other wrist branch", flip))
    one = stroke_path([stroke], [(0, False)])
    for label, seed in seeds:
        jp = solve_gun_path(model, one, options, seed_q=seed)
        if jp.success.all():
            yield label, StrokeSolution.of(jp, np.arange(len(stroke.points)), replanned=label)


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix of ``angle`` about the unit ``axis`` (Rodrigues)."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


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
    """Smallest clearance along a joint trajectory, between the samples as well as at them.

    The path is the samples joined by straight joint-space lines, split wherever two
    samples are more than ``max_joint_step_rad`` apart in any joint (0.002 rad is 4 mm of
    sweep at 2 m reach). A signed-distance query at one configuration bounds the clearance
    at the next ones: no robot point moves further than sum_j r_j |dq_j| (r_j: the farthest
    any collision geometry outboard of joint j gets from its axis), two robot bodies
    approach each other by at most twice that. So the walk queries again only where that
    bound would eat the clearance above ``required_m``; where the clearance is small it
    queries every configuration, and around the smallest one found it queries all of them,
    so the minimum (and where it is) is that of a query at every configuration.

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
    ctx = model._ctx()
    lever = 2.0 * _joint_levers(model, qs[:: max(1, len(qs) // 40)], ctx)
    travel = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(qs, axis=0)) @ lever)])
    dist = np.full(len(qs), np.nan)
    pairs: dict[int, tuple[str, str] | None] = {}

    def query(i: int) -> float:
        if np.isnan(dist[i]):
            dist[i], pairs[i] = model.clearance(qs[i], ctx, max_distance_m)
        return dist[i]

    i = 0
    while i < len(qs) - 1:
        room = 0.9 * (min(query(i), max_distance_m) - required_m)
        j = int(np.searchsorted(travel, travel[i] + room, side="right")) - 1
        i = min(max(i + 1, j), len(qs) - 1)
    query(len(qs) - 1)
    checked = np.flatnonzero(~np.isnan(dist))
    k = int(np.argmin(np.where(np.isnan(dist), np.inf, dist)))
    pos = int(np.searchsorted(checked, k))
    lo, hi = checked[max(0, pos - 1)], checked[min(len(checked) - 1, pos + 1)]
    for i in range(lo, hi + 1):  # the minimum as a query at every configuration finds it
        query(i)
    best = int(np.argmin(np.where(np.isnan(dist), np.inf, dist)))
    d = float(dist[best])
    found = math.isfinite(d)
    return SweptClearance(
        d,
        float(ts[best]) if found else math.nan,
        pairs.get(best) if found else None,
        int(np.count_nonzero(~np.isnan(dist))),
        max_distance_m,
    )


def _joint_levers(model: RobotModel, qs: np.ndarray, ctx) -> np.ndarray:
    """Per joint (plant velocity order), the farthest that any robot collision geometry
    outboard of it gets from its axis over the configurations ``qs`` (bounding spheres),
    plus 10 % and 2 cm for the motion in between; inf for a joint that is not revolute."""
    plant = model.plant
    inspector = model.scene_graph.model_inspector()
    robot = plant.GetBodyByName(model.description.base_link).model_instance()
    spheres = {  # body index -> [(centre in the body frame, radius)]
        b: [
            (inspector.GetPoseInFrame(g).translation(), _bounding_radius(inspector.GetShape(g)))
            for g in plant.GetCollisionGeometriesForBody(plant.get_body(b))
        ]
        for b in plant.GetBodyIndices(robot)
    }
    joints = [plant.get_joint(j) for j in plant.GetJointIndices(robot)]
    joints = [jt for jt in joints if jt.num_velocities() == 1]
    out = np.full(plant.num_velocities(), np.inf)
    world = plant.world_frame()
    for joint in joints:
        if joint.type_name() != "revolute":
            continue
        outboard = plant.GetBodiesKinematicallyAffectedBy([joint.index()])
        r = 0.0
        for qk in qs:
            plant.SetPositions(ctx, qk)
            X = plant.CalcRelativeTransform(ctx, world, joint.frame_on_child())
            o, axis = X.translation(), X.rotation().matrix() @ joint.revolute_axis()
            for b in outboard:
                X_WB = plant.EvalBodyPoseInWorld(ctx, plant.get_body(b))
                for c, rad in spheres.get(b, ()):
                    v = X_WB.multiply(c) - o
                    r = max(r, float(np.linalg.norm(v - (v @ axis) * axis)) + rad)
        out[joint.velocity_start()] = 1.1 * r + 0.02
    return out


def _bounding_radius(shape) -> float:
    """Radius of a sphere about the shape's frame origin that holds the shape."""
    from pydrake.geometry import Box, Capsule, Convex, Cylinder, Ellipsoid, Mesh, Sphere

    if isinstance(shape, Box):
        return 0.5 * float(np.linalg.norm([shape.width(), shape.depth(), shape.height()]))
    if isinstance(shape, Cylinder):
        return math.hypot(shape.radius(), 0.5 * shape.length())
    if isinstance(shape, Sphere):
        return shape.radius()
    if isinstance(shape, Capsule):
        return shape.radius() + 0.5 * shape.length()
    if isinstance(shape, Ellipsoid):
        return max(shape.a(), shape.b(), shape.c())
    if isinstance(shape, Convex | Mesh):
        hull = shape.GetConvexHull()
        v = np.array([hull.vertex(i) for i in range(hull.num_vertices())])
        return float(np.linalg.norm(v, axis=1).max()) if len(v) else 1.0
    return 1.0
