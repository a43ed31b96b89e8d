"""`spraystack plan`: the whole chain from a cell config to a timed joint trajectory.

workpiece → patches → strokes (`stack.jobs.paths.plan_paths`) → TTOI tour → gun path →
Drake IK → TOPP-RA timing → trajectory file, and the coating predicted from the *timed*
TCP path (acceleration zones and valve delays included).
"""

from __future__ import annotations

import hashlib
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from stack.errors import PlanningError
from stack.motion.trajectory import ValveDelays, ValveEvent

if TYPE_CHECKING:  # pragma: no cover
    from stack.jobs.paths import CoatingCheck, PathsResult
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
    model, time_s: np.ndarray, q: np.ndarray, valve_events, delays: ValveDelays, tcp_axes=None
) -> SprayProgram:
    """The gun as planned: TCP by forward kinematics of ``q`` (``tcp_axes``: already
    computed, positions and spray axes), paint flowing per the valve events and delays.
    Both the plan's report and a run's comparison predict from this."""
    from stack.surface.coating import SprayProgram

    tcp, axes = tcp_axes if tcp_axes is not None else model.tcp_points_axes(q)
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
    # which TTOI order was kept and the cycle time of each (see _plan_orders)
    ttoi_choice: dict = field(default_factory=dict)
    seconds_cpu: dict[str, float] = field(default_factory=dict)
    ik_passes: dict = field(default_factory=dict)
    replanned: list = field(default_factory=list)  # strokes re-solved to hold the gun speed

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
            "transitions": dict(t.transitions),
            "tool_speed_within_2pct_of_commanded_fraction": float(
                t.tool_speed_within_tol_of_commanded_fraction
            ),
            "peak_torque_fraction": dict(
                zip(self.robot.joint_names, t.peak_torque_fraction, strict=False)
            ),
            "gravity_torque_fraction": dict(
                zip(self.robot.joint_names, t.gravity_torque_fraction, strict=False)
            ),
            "replanned_strokes": list(self.replanned),
            "ik_passes": dict(self.ik_passes),
            "samples": int(len(self.trajectory.time_s)),
            "control_period_s": float(self.trajectory.control_period_s),
            "seconds": {k: round(v, 3) for k, v in self.seconds.items()},
            "seconds_cpu": {k: round(v, 3) for k, v in self.seconds_cpu.items()},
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


class _Clock:
    """Wall and CPU seconds per planning stage (``seconds`` / ``seconds_cpu`` in the report)."""

    def __init__(self):
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}

    @contextmanager
    def __call__(self, stage: str):
        w, c = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            self.wall[stage] = self.wall.get(stage, 0.0) + time.perf_counter() - w
            self.cpu[stage] = self.cpu.get(stage, 0.0) + time.process_time() - c


def plan_cell(cfg: Scenario, progress: bool = False) -> PlanResult:
    from stack.jobs.paths import check_coating, plan_paths
    from stack.motion.kinematics import swept_clearance
    from stack.motion.place import early_reach_check
    from stack.motion.robot import build_robot_model, load_robot_description
    from stack.motion.setpoints import paint_setpoints
    from stack.motion.timing import time_joint_path
    from stack.motion.trajectory import from_timed

    clock = _Clock()

    def workspace_m() -> float:  # a file without units: the reading no larger than the reach
        from stack.motion.place import robot_reach

        return robot_reach(build_robot_model(load_robot_description(cfg.robot.robot_yaml())))

    with clock("paths"):
        paths = plan_paths(cfg, progress=progress, workspace_m=workspace_m)
    clock.wall.update({f"paths.{k}": v for k, v in paths.seconds.items()})

    with clock("robot_model"):
        desc = load_robot_description(cfg.robot.robot_yaml())
        pose = cfg.robot.base_pose.as_dict()
        mesh = paths.workpiece.mesh
        model = build_robot_model(desc, base_pose=pose, workpiece=mesh)

    with clock("reach_check"):
        early_reach_check(model, cfg, paths)  # an unreachable cell fails in seconds, not minutes

    orders = _plan_orders(cfg, paths, model, clock, progress)
    ttoi_choice = {"cost": cfg.planner.ttoi.cost}
    for o in orders.timed:
        key = "distance" if o.label == "distance" else "time"
        ttoi_choice[f"cycle_time_s_{key}_order"] = float(o.layout.cycle_time_s)
    if cfg.planner.ttoi.cost == "robot_time" and cfg.planner.ttoi.granularity == "stroke":
        if orders.candidates == 1:  # the robot-time order is the distance order
            ttoi_choice["cycle_time_s_time_order"] = ttoi_choice["cycle_time_s_distance_order"]
        ttoi_choice.setdefault("cycle_time_s_time_order", None)  # None: its IK failed
    best = min(orders.timed, key=lambda o: (o.layout.cycle_time_s, o.label != "distance"))
    ttoi_choice["order_used"] = best.label
    joint_path, path = best.joint_path, best.path
    with clock("timing"):  # only the order kept is sampled and verified
        timed = best.layout.sample()

    clearance = None
    if model.has_collision_environment:
        need = cfg.planner.swept_clearance_m
        follow: set[int] = set()
        while True:
            with clock("swept_clearance"):
                clearance = swept_clearance(model, timed.time_s, timed.q, required_m=need)
            j = timed.join_at(clearance.time_s) if clearance.min_clearance_m < need else None
            if j is None or j in follow:
                break
            follow.add(j)  # a blend cut a corner too close: fly that one along the air move
            with clock("timing"):
                timed = time_joint_path(
                    model, path, joint_path, cfg.planner.timing, orders.cache, frozenset(follow)
                )
        if clearance.min_clearance_m < need:
            a, b = clearance.pair
            raise PlanningError(
                f"the timed trajectory brings {a} within {clearance.min_clearance_m / MM:.1f} "
                f"mm of {b} at t = {clearance.time_s:.2f} s; "
                f"planner.swept_clearance_mm is {cfg.planner.swept_clearance_mm:g}"
            )

    with clock("coating_timed"):
        delays = timed.valve_delays
        program = planned_spray_program(
            model, timed.time_s, timed.q, timed.valve_events, delays,
            (timed.tcp_position_m, timed.tcp_axis),
        )  # fmt: skip
        coating = check_coating(paths, program)

    planning = {
        "paint": cfg.paint.model_dump(mode="json"),
        "raster": cfg.raster.model_dump(mode="json"),
        "ttoi": cfg.planner.ttoi.model_dump(mode="json"),
        "speed_m_s": paths.overlap.speed_m_s,
        "spacing_m": paths.overlap.spacing_m,
        "base_pose": pose,
        "part": paths.workpiece.source,
        "paint_setpoints": paint_setpoints(desc.gun).to_dict(),  # what the valve commands
    }
    trajectory = from_timed(timed, model.robot_id, cell=cfg.identity(), planning=planning)
    result = PlanResult(
        paths,
        best.tour,
        path,
        model,
        joint_path,
        timed,
        trajectory,
        coating,
        clearance,
        clock.wall,
        ttoi_choice,
    )
    result.seconds_cpu = clock.cpu
    result.ik_passes = orders.ik_report()
    result.replanned = orders.replanned
    return result


# -- TTOI orders to time (issue 15): by TCP distance, and by estimated robot move time -----
@dataclass
class _Order:
    label: str  # "distance" or "robot_time"
    tour: object  # as reported
    path: GunPath
    joint_path: object
    layout: object  # timing.TimingLayout


@dataclass
class _Orders:
    """The tour orders a plan compares, all sharing one IK pass over the stroke poses."""

    timed: list[_Order]
    candidates: int
    strokes: object  # kinematics.StrokeSolutions
    air_poses: dict[str, int]
    replanned: list[dict]
    cache: object  # timing.TimingCache

    def ik_report(self) -> dict:
        r = self.strokes.report
        return {
            "stroke_poses": int(r.poses),
            "stroke_pass_seconds": round(self.strokes.seconds, 3),
            "air_poses_per_order": dict(self.air_poses),
            "stroke_timings_reused": int(self.cache.hits),
        }


def _stroke_visits(tour) -> list[tuple[int, bool]]:
    return [(v.segment, bool(v.reversed)) for v in tour.visits]


def _plan_orders(cfg: Scenario, paths: PathsResult, model, clock, progress: bool) -> _Orders:
    """Distance order, then the one IK pass over the strokes (in that order), the
    robot-time order from the strokes' solved end configurations, and per order its air
    moves' IK and its timing (the strokes' timing shared)."""
    from stack import ttoi
    from stack.motion.kinematics import solve_strokes, solve_tour
    from stack.motion.timing import TimingCache, lay_out_timing

    tc = cfg.planner.ttoi
    home_tcp = model.tcp_points_axes(model.home)[0][0] if tc.start_at_home else None
    obstacle = paths.workpiece.mesh if tc.avoid_part else None
    ik_options, timing_options = cfg.planner.ik, cfg.planner.timing
    solver = {
        "method": tc.method,
        "home": home_tcp,
        "seed": tc.seed,
        "iterations": tc.iterations,
        "time_limit": tc.time_limit_s,
    }
    cost = ttoi.AirMoveCost(retract=tc.retract_m, obstacle=obstacle)
    strokes = paths.strokes
    with clock("ttoi"):
        if tc.granularity == "patch":
            rasters = [[s for s in strokes if s.patch == p] for p in range(len(paths.patches))]
            rasters = [r for r in rasters if r]
            rep = ttoi.order_patches(rasters, cost=cost, **solver)
            strokes, tour = ttoi.expand_patch_tour(rasters, rep)
        else:
            tour = rep = ttoi.order_strokes(strokes, cost=cost, **solver)
    with clock("ik"):
        solved = solve_strokes(
            model, strokes, _stroke_visits(tour), ik_options, seed_q=model.home, progress=progress
        )
    if solved.report.success_fraction < 1.0:
        raise PlanningError(unreached_message(solved.joint_path, solved.path, paths, model))
    cache = TimingCache()  # the strokes' timing, shared by the re-plan and every order
    with clock("ik"):
        replanned = replan_slow_strokes(model, solved, ik_options, timing_options, cache)
    candidates = [("distance", rep, tour)]
    if tc.cost == "robot_time" and tc.granularity == "stroke":
        with clock("ttoi"):
            q = solved.end_configs()
            if home_tcp is not None:
                q = np.vstack([q, model.home])
            rt = ttoi.RobotTimeCost(q, model.velocity_limits, model.acceleration_limits)
            tour_t = ttoi.order_strokes(strokes, cost=rt, **solver)
        if tour_t.visits != tour.visits:
            candidates.append(("robot_time", tour_t, tour_t))
    timed, air = [], {}
    for label, rep_k, tour_k in candidates:
        with clock("ttoi"):
            path = ttoi.gun_path(
                strokes, tour_k, retract=tc.retract_m, step=cfg.planner.air_step_m,
                obstacle=obstacle, home=home_tcp,
            )  # fmt: skip
        with clock("ik"):
            jp = solve_tour(model, path, solved, ik_options, seed_q=model.home)
        air[label] = int(np.sum(np.asarray(path.stroke_id) < 0))
        if jp.report.success_fraction < 1.0:
            if label == "distance":
                raise PlanningError(unreached_message(jp, path, paths, model))
            continue  # the time order is only an alternative: keep the distance order
        with clock("timing"):
            t = lay_out_timing(model, path, jp, timing_options, cache=cache)
        timed.append(_Order(label, rep_k, path, jp, t))
    return _Orders(timed, len(candidates), solved, air, replanned, cache)


def replan_slow_strokes(model, solved, ik_options, timing_options, cache=None) -> list[dict]:
    """Item 2 of issue 22: a stroke whose joints cannot hold its gun speed is solved again
    with the gun rolled about its spray axis and on the other wrist branch; the solution
    that allows the highest uniform speed is kept. Returns what changed, per stroke."""
    from stack.motion.kinematics import stroke_alternatives
    from stack.motion.timing import TimingCache, stroke_speed_limit

    cache = cache if cache is not None else TimingCache()
    out = []
    for k, stroke in enumerate(solved.strokes):
        sol = solved.solutions[k]
        sigma, limiting, _ = stroke_speed_limit(model, sol.q, stroke, timing_options, cache)
        if sigma >= 1.0:
            continue
        best, best_sigma = None, sigma
        for _label, alt in stroke_alternatives(model, stroke, sol, ik_options):
            s2, _, _ = stroke_speed_limit(model, alt.q, stroke, timing_options, cache)
            if s2 > best_sigma + 1e-3:
                best, best_sigma = alt, s2
            if s2 >= 1.0:
                break
        entry = {
            "stroke": k,
            "patch": int(stroke.patch),
            "speed_fraction_before": round(sigma, 4),
            "limiting_before": limiting,
            "speed_fraction_after": round(min(best_sigma, 1.0), 4),
            "how": best.replanned if best is not None else "no better solution found",
        }
        if best is not None:
            solved.solutions[k] = best
        out.append(entry)
    return out


def plan_warnings(report: dict, cfg: Scenario, min_in_tolerance: float) -> list[str]:
    """One line per way the plan misses what was asked of it (empty: none). Built here for
    the plan's report.json and repeated by `spraystack run` from that report.

    The film check reads the film predicted from the *timed* path; when strokes were re-timed
    slower than the raster needs (the robot cannot reach that gun speed) it says so, since the
    film is then thicker by the same factor and the remedy is the paint spec, not the robot.
    """
    out = []
    t, ideal = report["thickness_um"], report["thickness_um_ideal_path"]
    q, tol = cfg.paint.target_um, cfg.paint.tolerance_um
    share = 100 * t["within_tolerance_fraction"]
    if share < min_in_tolerance:
        text = (
            f"film: only {share:.1f} % of {t['samples']} points within {q:g} ± {tol:g} µm "
            f"(mean {t['mean']:.1f}, min {t['min']:.1f}, max {t['max']:.1f} µm; "
            f"--min-in-tolerance {min_in_tolerance:g} %)"
        )
        # plan times with on_unreachable_speed "reduce" ("raise" stops it): every issue's
        # stroke was slowed down
        slowed = report["timing"].get("speed_issues", [])
        if slowed:
            want = max(i["target_speed_m_s"] for i in slowed)
            lo, hi = (f(i["reachable_speed_m_s"] for i in slowed) for f in (min, max))
            reach = (
                f"{1e3 * lo:.0f}"
                if round(1e3 * lo) == round(1e3 * hi)
                else (f"{1e3 * lo:.0f}-{1e3 * hi:.0f}")
            )
            # a longer lead-in helps an acceleration-limited stroke that is a little short
            lead = want / lo < 1.5 and any(
                "lead-in" in i.get("limiting", "") or "lead-out" in i.get("limiting", "")
                for i in slowed
            )
            raster = report.get("speed_mm_s")
            speeds = (
                f"the {1e3 * want:.0f} mm/s"
                if raster is None or 1e3 * want <= 1.02 * raster
                else f"their target speeds ({raster:.0f} mm/s raster speed, up to "
                f"{1e3 * want:.0f} mm/s where seam tuning speeds the gun up)"
            )
            text += (
                f": {len(slowed)} of {report['strokes']} strokes were painted slower than "
                f"{speeds} this film needs (reachable {reach} mm/s), so their film is up to "
                f"{want / lo:.2g}x thicker; "
                + ("lengthen raster.lead_mm, " if lead else "")
                + "lower the flow (paint.params.peak_rate_um_s) or raise paint.target_um so "
                "the gun speed is reachable"
            )
        elif 100 * ideal["within_tolerance_fraction"] < min_in_tolerance:
            text += (
                f": the strokes miss it before timing too "
                f"({100 * ideal['within_tolerance_fraction']:.1f} % on the ideal path); check "
                "paint.*, raster.* and the part"
            )
        else:
            text += (
                f": the ideal path gives {100 * ideal['within_tolerance_fraction']:.1f} %, so "
                "timing loses it (speed ramps, valve delays): see tcp_speed.png"
            )
        out.append(text)
    if not report["joint_limits_ok"]:
        margin = cfg.planner.ik.joint_limit_margin_rad
        out.append(
            "the timed trajectory violates joint limits (see joints.png): raise "
            f"planner.ik.joint_limit_margin_rad (now {margin:g}) so the IK keeps further inside "
            "them, or move the robot (robot.base_pose; `spraystack place` searches one)"
        )
    out += [f"timing: {w}" for w in report["timing"].get("warnings", [])]
    if report.get("ttoi", {}).get("stopped_by") == "time_limit":
        out.append(
            "ttoi: the search was cut short by planner.ttoi.time_limit_s, so the tour depends "
            "on the machine's load; raise the limit or lower planner.ttoi.iterations"
        )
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
    k = max(1, len(timed.time_s) // 1500)  # ~3 points per pixel of an axis draw the same
    t, q, qd = timed.time_s[::k], timed.q[::k], timed.qd[::k]
    n = len(model.joint_names)
    fig, axes = plt.subplots(n, 2, figsize=(12, 1.6 * n + 1), sharex=True)
    for j, name in enumerate(model.joint_names):
        ax = axes[j, 0]
        ax.plot(t, np.degrees(q[:, j]), lw=0.8)
        for lim in (model.position_lower[j], model.position_upper[j]):
            if np.isfinite(lim):
                ax.axhline(np.degrees(lim), color="tab:red", ls="--", lw=0.7)
        ax.set_ylabel(f"{name}\n(deg)", fontsize=8)
        ax = axes[j, 1]
        ax.plot(t, np.degrees(qd[:, j]), lw=0.8, color="tab:orange")
        v = np.degrees(model.velocity_limits[j])
        ax.axhline(v, color="tab:red", ls="--", lw=0.7)
        ax.axhline(-v, color="tab:red", ls="--", lw=0.7)
        ax.set_ylabel("deg/s", fontsize=8)
    axes[0, 0].set_title("joint position (limits dashed)")
    axes[0, 1].set_title("joint velocity (limits dashed)")
    axes[-1, 0].set_xlabel("time (s)")
    axes[-1, 1].set_xlabel("time (s)")
    # fixed margins: tight_layout measures every tick label of the 12 axes (0.4 s)
    fig.subplots_adjust(left=0.08, right=0.98, top=0.96, bottom=0.05, hspace=0.3, wspace=0.2)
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
