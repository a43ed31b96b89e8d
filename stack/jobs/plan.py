"""`spraystack plan`: the whole chain from a cell config to a timed joint trajectory.

workpiece → patches → strokes (`stack.jobs.paths.plan_paths`) → TTOI tour → gun path →
Drake IK → TOPP-RA timing → trajectory file, and the coating predicted from the *timed*
TCP path (acceleration zones and valve delays included).
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stack.errors import PlanningError
from stack.jobs.paths import CoatingCheck, PathsResult, check_coating, plan_paths
from stack.motion.trajectory import ValveDelays, ValveEvent
from stack.scenario import Scenario
from stack.surface.coating import SprayProgram
from stack.surface.raster import GunPath

MM = 1e-3


def paint_flow(time_s: np.ndarray, valve_events, delays: ValveDelays) -> np.ndarray:
    """Whether paint actually leaves the gun at each sample: valve commands land after the
    valve's opening / closing delay (the planner already advanced the commands by them)."""
    flowing = np.zeros(len(time_s), bool)
    state, since = False, 0.0
    changes = []
    for e in map(ValveEvent.of, valve_events):
        changes.append((e.time_s + (delays.open_s if e.open else delays.close_s), e.open))
    for t, is_open in sorted(changes):
        flowing[(time_s >= since) & (time_s < t)] = state
        state, since = is_open, t
    flowing[time_s >= since] = state
    return flowing


def planned_spray_program(
    model, time_s: np.ndarray, q: np.ndarray, valve_events, delays: ValveDelays
) -> SprayProgram:
    """The gun as planned: TCP by forward kinematics of ``q``, paint flowing per the valve
    events and delays. Both the plan's report and a run's comparison predict from this."""
    tcp, axes = model.tcp_points_axes(q)
    flowing = paint_flow(time_s, valve_events, delays)
    return SprayProgram.from_samples(tcp, axes, time_s, flowing)


FILM_POINTS = "film_points.npz"


def trajectory_digest(traj) -> str:
    """sha256 of a trajectory's samples (what a saved prediction belongs to)."""
    h = hashlib.sha256()
    for a in (traj.time_s, traj.q, traj.valve_open):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


@dataclass(frozen=True)
class FilmPoints:
    """Where a run measures the film — the painted vertices, then the gauge points — with
    the plan's prediction there. Saved with the plan (``film_points.npz``), so
    ``run --trajectory`` needs neither the part re-planned nor the film re-predicted."""

    vertex_ids: np.ndarray  # (V,) painted workpiece vertices
    sample_points: np.ndarray  # (S, 3) gauge points, m
    sample_normals: np.ndarray  # (S, 3)
    planned_um: np.ndarray  # (V + S,) predicted film from the timed trajectory
    painted_faces: np.ndarray  # faces in some patch (for the pictures)
    trajectory_sha256: str

    @property
    def n_vertices(self) -> int:
        return len(self.vertex_ids)

    @classmethod
    def of(cls, paths: PathsResult, coating: CoatingCheck, traj) -> FilmPoints:
        return cls(
            np.asarray(coating.vertex_ids),
            np.asarray(coating.sample_points, float),
            np.asarray(coating.sample_normals, float),
            np.concatenate([coating.vertex_film_um, coating.sample_film_um]),
            np.flatnonzero(paths.patches.face_patch >= 0),
            trajectory_digest(traj),
        )

    def save(self, out: Path) -> None:
        from stack.io import write_stream_atomic

        arrays = {k: getattr(self, k) for k in self.__dataclass_fields__}
        arrays["trajectory_sha256"] = np.array(self.trajectory_sha256)
        write_stream_atomic(Path(out) / FILM_POINTS, lambda f: np.savez_compressed(f, **arrays))

    @classmethod
    def load(cls, plan_dir: Path, traj) -> FilmPoints | None:
        """The saved points, or None when the plan has none or they are for another
        trajectory (an older plan, an edited file): then the part is planned again."""
        path = Path(plan_dir)
        path = (path if path.is_dir() else path.parent) / FILM_POINTS
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                fp = cls(*(z[k] for k in cls.__dataclass_fields__ if k != "trajectory_sha256"),
                         str(z["trajectory_sha256"]))  # fmt: skip
        except (OSError, ValueError, KeyError):
            return None
        if fp.trajectory_sha256 != trajectory_digest(traj):
            return None
        n = fp.n_vertices + len(fp.sample_points)
        if fp.planned_um.shape != (n,) or fp.sample_normals.shape != fp.sample_points.shape:
            return None
        return fp


@dataclass
class PlanResult:
    paths: PathsResult
    tour: object
    gun_path: GunPath
    robot: object
    joint_path: object
    timed: object
    trajectory: object
    coating: CoatingCheck
    clearance: object = None  # kinematics.SweptClearance, None without collision geometry
    seconds: dict[str, float] = field(default_factory=dict)
    # which TTOI order was kept and the cycle time of each (see order_candidates)
    ttoi_choice: dict = field(default_factory=dict)

    def report(self) -> dict:
        t = self.timed.report
        jp = self.joint_path.report
        c = self.coating
        return {
            "cell": self.trajectory.cell,
            "robot": self.trajectory.robot.to_dict(),
            "part": self.paths.workpiece.source,
            "patches": len(self.paths.patches),
            "strokes": len(self.paths.strokes),
            "poses": int(jp.poses),
            "ik_success_fraction": float(jp.success_fraction),
            "cycle_time_s": float(t.cycle_time_s),
            "spray_time_s": float(t.spray_time_s),
            "path_length_m": {k: float(v) for k, v in t.path_length_m.items()},
            "tool_speed_within_2pct_fraction": float(t.tool_speed_within_2pct_fraction),
            "joint_limits_ok": bool(t.joint_limits_ok),
            "swept_clearance": self.clearance.to_dict() if self.clearance else None,
            "thickness_um": c.samples.to_json(),
            "thickness_um_vertices": c.vertices.to_json(),
            "thickness_um_ideal_path": self.paths.coating.samples.to_json(),
            "coating": c.paint_json(),
            "speed_mm_s": self.paths.overlap.speed_m_s / MM,
            "spacing_mm": self.paths.overlap.spacing_m / MM,
            "ttoi": {
                "method": self.tour.method,
                "transition_length_m": float(self.tour.transition_length),
                "total_length_m": float(self.tour.total_length),
                "seconds": float(self.tour.seconds),
                "stopped_by": self.tour.stopped_by,
                "iterations": self.tour.iterations,
                **self.ttoi_choice,
            },
            "reachability": jp.to_dict(),
            "timing": t.to_dict(),
            "samples": int(len(self.trajectory.time_s)),
            "control_period_s": float(self.trajectory.control_period_s),
            "seconds": {k: round(v, 3) for k, v in self.seconds.items()},
            "notes": self.paths.summary()["notes"],
        }


def ordered_gun_path(cfg: Scenario, paths: PathsResult, model, method: str | None = None):
    """TTOI tour of the strokes (``method`` overrides planner.ttoi.method) and the gun path
    that flies it: (tour as reported, GunPath)."""
    from stack import ttoi

    tc = cfg.planner.ttoi
    mesh = paths.workpiece.mesh
    home_tcp = model.tcp_points_axes(model.home)[0][0] if tc.start_at_home else None
    obstacle = mesh if tc.avoid_part else None
    retract = tc.retract_m
    strokes = paths.strokes
    solver = {
        "method": method or tc.method,
        "retract": retract,
        "obstacle": obstacle,
        "home": home_tcp,
        "seed": tc.seed,
        "iterations": tc.iterations,
        "time_limit": tc.time_limit_s,
    }
    if tc.granularity == "patch":
        rasters = [[s for s in strokes if s.patch == p] for p in range(len(paths.patches))]
        rasters = [r for r in rasters if r]
        tour_for_report = ttoi.order_patches(rasters, **solver)
        strokes, tour = ttoi.expand_patch_tour(rasters, tour_for_report)
    else:
        tour = tour_for_report = ttoi.order_strokes(strokes, **solver)
    path = ttoi.gun_path(
        strokes,
        tour,
        retract=retract,
        step=cfg.planner.air_step_m,
        obstacle=obstacle,
        home=home_tcp,
    )
    return tour_for_report, path


def unreached_message(joint_path, path: GunPath, paths: PathsResult, model) -> str:
    """The IK summary, then where and why poses are not reached, and what to do."""
    from stack.motion.place import diagnose_unreached, robot_reach

    r = joint_path.report
    patch_of = {k: int(s.patch) for k, s in enumerate(path.strokes)}
    why = diagnose_unreached(
        np.asarray(path.points),
        np.asarray(path.stroke_id),
        patch_of,
        ~np.asarray(joint_path.success, bool),
        model.X_WB.translation(),
        robot_reach(model),
        [i.limit_joints for i in r.issues],
    )
    return (
        f"{r.summary()}; {why}; move the robot (robot.base_pose) — `spraystack place "
        "CELL.yaml` searches a base pose that reaches the part"
    )


def plan_cell(cfg: Scenario, progress: bool = False) -> PlanResult:
    from stack import ttoi
    from stack.motion.kinematics import solve_gun_path, swept_clearance
    from stack.motion.place import early_reach_check
    from stack.motion.robot import build_robot_model, load_robot_description
    from stack.motion.timing import time_joint_path
    from stack.motion.trajectory import from_timed

    seconds: dict[str, float] = {}
    t0 = time.perf_counter()

    def workspace_m() -> float:  # a file without units: the reading no larger than the reach
        from stack.motion.place import robot_reach

        return robot_reach(build_robot_model(load_robot_description(cfg.robot.robot_yaml())))

    paths = plan_paths(cfg, progress=progress, workspace_m=workspace_m)
    seconds.update({f"paths.{k}": v for k, v in paths.seconds.items()})
    seconds["paths"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    desc = load_robot_description(cfg.robot.robot_yaml())
    pose = cfg.robot.base_pose.as_dict()
    mesh = paths.workpiece.mesh
    model = build_robot_model(desc, base_pose=pose, workpiece=mesh)
    seconds["robot_model"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    early_reach_check(model, cfg, paths)  # an unreachable cell fails in seconds, not minutes
    seconds["reach_check"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    tc = cfg.planner.ttoi
    home_tcp = model.tcp_points_axes(model.home)[0][0] if tc.start_at_home else None
    obstacle = mesh if tc.avoid_part else None
    retract = tc.retract_m
    ik_options = cfg.planner.ik
    candidates = order_candidates(cfg, paths, model, home_tcp, obstacle, ik_options)
    seconds["ttoi"] = time.perf_counter() - t0

    timing_options = cfg.planner.timing
    timed_orders = []
    for label, tour_rep, strokes, tour in candidates:
        t0 = time.perf_counter()
        path = ttoi.gun_path(
            strokes,
            tour,
            retract=retract,
            step=cfg.planner.air_step_m,
            obstacle=obstacle,
            home=home_tcp,
        )
        seconds["ttoi"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        joint_path = solve_gun_path(model, path, ik_options, seed_q=model.home, progress=progress)
        seconds["ik"] = seconds.get("ik", 0.0) + time.perf_counter() - t0
        if joint_path.report.success_fraction < 1.0:
            if label == "distance":
                raise PlanningError(unreached_message(joint_path, path, paths, model))
            continue  # the time order is only an alternative: keep the distance order
        t0 = time.perf_counter()
        timed = time_joint_path(model, path, joint_path, timing_options)
        seconds["timing"] = seconds.get("timing", 0.0) + time.perf_counter() - t0
        timed_orders.append((label, tour_rep, path, joint_path, timed))
    ttoi_choice = {"cost": tc.cost}
    for label, *_, timed in timed_orders:
        key = "distance" if label == "distance" else "time"
        ttoi_choice[f"cycle_time_s_{key}_order"] = float(timed.report.cycle_time_s)
    if tc.cost == "robot_time" and tc.granularity == "stroke":
        if len(candidates) == 1:  # the robot-time order is the distance order
            ttoi_choice["cycle_time_s_time_order"] = ttoi_choice["cycle_time_s_distance_order"]
        ttoi_choice.setdefault("cycle_time_s_time_order", None)  # None: its IK failed
    label, tour_for_report, path, joint_path, timed = min(
        timed_orders, key=lambda o: (o[4].report.cycle_time_s, o[0] != "distance")
    )
    ttoi_choice["order_used"] = label

    clearance = None
    if model.has_collision_environment:
        t0 = time.perf_counter()
        need = cfg.planner.swept_clearance_m
        clearance = swept_clearance(model, timed.time_s, timed.q, required_m=need)
        seconds["swept_clearance"] = time.perf_counter() - t0
        if clearance.min_clearance_m < need:
            a, b = clearance.pair
            raise PlanningError(
                f"the timed trajectory brings {a} within {clearance.min_clearance_m / MM:.1f} "
                f"mm of {b} at t = {clearance.time_s:.2f} s; "
                f"planner.swept_clearance_mm is {cfg.planner.swept_clearance_mm:g}"
            )

    t0 = time.perf_counter()
    delays = timed.valve_delays
    program = planned_spray_program(model, timed.time_s, timed.q, timed.valve_events, delays)
    coating = check_coating(paths, program)
    seconds["coating_timed"] = time.perf_counter() - t0

    planning = {
        "paint": cfg.paint.model_dump(mode="json"),
        "raster": cfg.raster.model_dump(mode="json"),
        "ttoi": cfg.planner.ttoi.model_dump(mode="json"),
        "speed_m_s": paths.overlap.speed_m_s,
        "spacing_m": paths.overlap.spacing_m,
        "base_pose": pose,
        "part": paths.workpiece.source,
    }
    trajectory = from_timed(timed, model.robot_id, cell=cfg.identity(), planning=planning)
    return PlanResult(
        paths,
        tour_for_report,
        path,
        model,
        joint_path,
        timed,
        trajectory,
        coating,
        clearance,
        seconds,
        ttoi_choice,
    )


# -- TTOI orders to time (issue 15): by TCP distance, and by estimated robot move time -----
def stroke_end_configs(model, strokes, ik_options, home_q) -> np.ndarray:
    """Joint configuration at both ends of every stroke (2k: start, 2k+1: end), then home:
    one IK per end seeded from home (what the joint path starts from), the vertices in the
    order :func:`stack.ttoi.stroke_instance` numbers them."""
    from stack.motion.kinematics import GunPoseIK

    ik = GunPoseIK(model, ik_options)
    q = []
    for s in strokes:
        for i in (0, -1):
            ik.set_target(s.points[i], s.axes[i])
            q.append(ik.solve(home_q, trust=None).q)
    q.append(np.asarray(home_q, float))
    return np.array(q)


def order_candidates(cfg: Scenario, paths: PathsResult, model, home_tcp, obstacle, ik_options):
    """[(label, tour for the report, strokes as run, stroke tour)]: the distance order, and
    with ``planner.ttoi.cost: robot_time`` (stroke granularity) the robot-time order too,
    unless it is the same tour."""
    from stack import ttoi

    tc = cfg.planner.ttoi
    solver = {
        "method": tc.method,
        "home": home_tcp,
        "seed": tc.seed,
        "iterations": tc.iterations,
        "time_limit": tc.time_limit_s,
    }
    strokes = paths.strokes
    cost = ttoi.AirMoveCost(retract=tc.retract_m, obstacle=obstacle)
    if tc.granularity == "patch":
        rasters = [[s for s in strokes if s.patch == p] for p in range(len(paths.patches))]
        rasters = [r for r in rasters if r]
        rep = ttoi.order_patches(rasters, cost=cost, **solver)
        flat, tour = ttoi.expand_patch_tour(rasters, rep)
        return [("distance", rep, flat, tour)]
    tour = ttoi.order_strokes(strokes, cost=cost, **solver)
    out = [("distance", tour, strokes, tour)]
    if tc.cost == "robot_time":
        q = stroke_end_configs(model, strokes, ik_options, model.home)
        if home_tcp is None:
            q = q[:-1]
        rt = ttoi.RobotTimeCost(q, model.velocity_limits, model.acceleration_limits)
        tour_t = ttoi.order_strokes(strokes, cost=rt, **solver)
        if tour_t.visits != tour.visits:
            out.append(("robot_time", tour_t, strokes, tour_t))
    return out


def write_plan_outputs(result: PlanResult, out: Path, warnings: list[str] | None = None) -> dict:
    """trajectory.npz + trajectory.csv, report.json (with ``warnings`` if given), pictures;
    returns the report."""
    from stack.io import write_json_atomic
    from stack.motion.trajectory import write_trajectory
    from stack.surface.coating import plot_thickness_map

    write_trajectory(out, result.trajectory)
    paths, c = result.paths, result.coating
    FilmPoints.of(paths, c, result.trajectory).save(out)
    q_d, tol = paths.config.paint.target_um, paths.config.paint.tolerance_um
    film = np.zeros(len(paths.workpiece.mesh.vertices))
    film[c.vertex_ids] = c.vertex_film_um
    plot_thickness_map(
        paths.workpiece.mesh,
        np.flatnonzero(paths.patches.face_patch >= 0),
        film,
        q_d,
        tol,
        out / "thickness_map.png",
        title=f"{paths.workpiece.name}: film from the timed trajectory, "
        f"{100 * c.samples.within_tolerance_fraction:.1f} % of {c.samples.samples} points "
        f"in {q_d:g} ± {tol:g} µm",
        samples=c.sample_points,
        sample_film_um=c.sample_film_um,
    )
    plot_joints(result, out / "joints.png")
    plot_tool_speed(result, out / "tcp_speed.png")
    history = getattr(result.tour, "history", None)
    if history is not None and len(history):
        from stack.ttoi.convergence import plot_convergence

        plot_convergence(
            {result.tour.method: history},
            out / "ttoi_convergence.png",
            title=f"TTOI convergence ({result.tour.method})",
        )
    from stack.motion.plant import write_parser_log

    report = result.report()
    if warnings is not None:
        report["warnings"] = warnings
    report["drake_parser_warnings"] = len(result.robot.parser_warnings)
    write_parser_log(out, result.robot.parser_warnings)
    write_json_atomic(out / "report.json", report)
    return report


def plot_joints(result: PlanResult, path: Path) -> None:
    """Joint positions and velocities against their limits."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from stack.io import save_figure_atomic

    timed, model = result.timed, result.robot
    t = timed.time_s
    n = len(model.joint_names)
    fig, axes = plt.subplots(n, 2, figsize=(12, 1.6 * n + 1), sharex=True)
    for j, name in enumerate(model.joint_names):
        ax = axes[j, 0]
        ax.plot(t, np.degrees(timed.q[:, j]), lw=0.8)
        for lim in (model.position_lower[j], model.position_upper[j]):
            if np.isfinite(lim):
                ax.axhline(np.degrees(lim), color="tab:red", ls="--", lw=0.7)
        ax.set_ylabel(f"{name}\n(deg)", fontsize=8)
        ax = axes[j, 1]
        ax.plot(t, np.degrees(timed.qd[:, j]), lw=0.8, color="tab:orange")
        v = np.degrees(model.velocity_limits[j])
        ax.axhline(v, color="tab:red", ls="--", lw=0.7)
        ax.axhline(-v, color="tab:red", ls="--", lw=0.7)
        ax.set_ylabel("deg/s", fontsize=8)
    axes[0, 0].set_title("joint position (limits dashed)")
    axes[0, 1].set_title("joint velocity (limits dashed)")
    axes[-1, 0].set_xlabel("time (s)")
    axes[-1, 1].set_xlabel("time (s)")
    fig.tight_layout()
    save_figure_atomic(path, lambda tmp, fmt: fig.savefig(tmp, format=fmt, dpi=100))
    plt.close(fig)


def plot_tool_speed(result: PlanResult, path: Path) -> None:
    """TCP speed along the program with the target speed where paint lands."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from stack.io import save_figure_atomic

    timed = result.timed
    fig, ax = plt.subplots(figsize=(12, 4))
    ax.plot(timed.time_s, timed.tcp_speed_m_s * 1e3, lw=0.7, label="TCP speed")
    ax.plot(timed.time_s, timed.target_speed_m_s * 1e3, lw=1.5, label="target (painting)")
    ax.fill_between(
        timed.time_s,
        0,
        np.where(timed.valve_open, 1, 0) * np.nanmax(timed.tcp_speed_m_s) * 1e3,
        color="tab:green",
        alpha=0.08,
        step="mid",
        label="valve commanded open",
    )
    ax.set_xlabel("time (s)")
    ax.set_ylabel("mm/s")
    r = timed.report
    ax.set_title(
        f"cycle {r.cycle_time_s:.1f} s, spray {r.spray_time_s:.1f} s, "
        f"{100 * r.tool_speed_within_2pct_fraction:.1f} % of painted samples within ±2 % of v"
    )
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    save_figure_atomic(path, lambda tmp, fmt: fig.savefig(tmp, format=fmt, dpi=100))
    plt.close(fig)
