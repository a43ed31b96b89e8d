"""`spraystack run`: simulation-first commissioning of a cell.

Plan (or load) a trajectory, stream it through the HAL executor to the backend named in
the cell config (the Drake-simulated cell by default), and report what the simulated arm
and valve really did: tracking, valve on-time against the plan, the film deposited from the
*simulated* TCP next to the planned prediction, faults; plus pictures and a Meshcat replay.
"""

from __future__ import annotations

import gc
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stack.errors import ConfigError
from stack.hal.builder import active_cell
from stack.hal.executor import Executor, RunSummary
from stack.hal.interfaces import DriverContext
from stack.hal.protocols import ControlPeriodConstraint, SimulatedCell
from stack.hal.simulated import SimulationHost
from stack.io import write_json_atomic
from stack.jobs.outdir import RunDirectory, check_output_directory
from stack.jobs.paths import check_coating, deposition_model, load_part, plan_paths
from stack.jobs.plan import (
    FilmPoints,
    paint_flow,
    plan_cell,
    planned_spray_program,
    write_plan_outputs,
)
from stack.motion.trajectory import TrajectoryFile, load_trajectory
from stack.scenario import Scenario
from stack.surface.coating import ThicknessStats


@dataclass
class RunResult:
    summary: RunSummary
    report: dict
    out: Path


def _planned_program(traj: TrajectoryFile, model):
    """The gun as the file plans it (commanded TCP path, the file's valve delays)."""
    return planned_spray_program(model, traj.time_s, traj.q, traj.valve_events, traj.valve_delays)


def commission(
    cfg: Scenario,
    out: Path,
    trajectory: Path | None = None,
    realtime: bool = False,
    approach: bool | None = None,
    replay: bool = True,
    progress: bool = False,
) -> RunResult:
    from stack.motion.robot import build_robot_model, load_robot_description

    seconds: dict[str, float] = {}
    devices = cfg.devices()  # typed and checked when the scenario was read
    out = check_output_directory(out, "run")  # before the plan: a bad --out costs no plan
    t0 = time.perf_counter()
    desc = load_robot_description(cfg.robot.robot_yaml())
    pose = cfg.robot.base_pose.as_dict()
    plan = None
    if trajectory is None:
        plan = plan_cell(cfg, progress=progress)
        traj, model = plan.trajectory, plan.robot
        workpiece, deposition = plan.paths.workpiece, plan.paths.model
        points = FilmPoints.of(plan.paths, plan.coating, traj)
    else:
        traj = load_trajectory(trajectory, robot=desc)
        refuse_another_cells_plan(traj, cfg, trajectory)
        points = FilmPoints.load(trajectory, traj)
        if points is not None:  # saved with the plan: the part is only loaded
            deposition = deposition_model(cfg)
            workpiece, _ = load_part(cfg, deposition)
            refuse_points_off_the_part(points, workpiece.mesh, cfg, trajectory)
        else:  # an older plan: plan the part again to find the points and predict there
            paths = plan_paths(cfg, progress=progress)
            workpiece, deposition = paths.workpiece, paths.model
        model = build_robot_model(desc, base_pose=pose, workpiece=workpiece.mesh)
        if points is None:
            t0p = time.perf_counter()
            check = check_coating(paths, _planned_program(traj, model))
            points = FilmPoints.of(paths, check, traj)
            seconds["prediction"] = time.perf_counter() - t0p
    seconds["plan"] = time.perf_counter() - t0
    for role, device in devices.items():  # a driver that constrains the period says so
        if not isinstance(device, ControlPeriodConstraint):
            continue
        problem = device.control_period_problem(traj.control_period_s, cfg.device_key(role))
        if problem:
            raise ConfigError(f"trajectory control period {traj.control_period_s} s {problem}")
    with RunDirectory(out) as run_dir:
        if plan is not None:
            (out / "plan").mkdir()
            write_plan_outputs(plan, out / "plan")

        mesh = workpiece.mesh
        vertex_ids = points.vertex_ids
        n_vertices = points.n_vertices
        film_points = np.vstack([mesh.vertices[vertex_ids], points.sample_points])
        film_normals = np.vstack([workpiece.vertex_normals[vertex_ids], points.sample_normals])
        planned = points.planned_um

        t0 = time.perf_counter()
        simulated = cfg.simulated_settings()  # the devices hosted here, on the cell's transports
        context = DriverContext(
            robot=desc,
            control_period_s=traj.control_period_s,
            base_pose=pose,
            workpiece=workpiece,
            deposition_model=deposition,
            film_points=film_points,
            film_normals=film_normals,
            cell_id=cfg.identity(),
            initial_q=traj.q[0],
            log_dir=out,
            simulated_time=not realtime,
            replay=replay,
            simulated_roles=frozenset(simulated),
        )
        host = SimulationHost(simulated, devices, context) if simulated else None
        gc.collect()  # now, not in the real-time loop's start (the executor freezes instead)
        with active_cell(devices, context, host=host) as backend:
            seconds["backend"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            executor = Executor(
                backend,
                traj,
                cfg.executor,
                out,
                approach_check=_approach_check(model, cfg.planner.swept_clearance_m),
                realtime=realtime,
                approach=approach,
            )
            try:
                summary = executor.run()
            finally:
                run_dir.executed = executor.started
            seconds["execute"] = time.perf_counter() - t0
            simulator = backend.capability(SimulatedCell)
            film = tracking = spray_time = None
            if simulator is not None:
                film = simulator.film_um()
                tracking = simulator.tracking()
                spray_time = simulator.simulated_spray_time_s()
                if replay and film is not None:
                    t0 = time.perf_counter()
                    vertex_film = np.zeros(len(mesh.vertices))
                    vertex_film[vertex_ids] = film[:n_vertices]
                    simulator.save_replay(
                        out / "replay.html",
                        film_um=vertex_film,
                        target_um=cfg.paint.target_um,
                        tolerance_um=cfg.paint.tolerance_um,
                    )
                    seconds["replay"] = time.perf_counter() - t0
            drivers_report = backend.run_report()

        q_d, tol = cfg.paint.target_um, cfg.paint.tolerance_um
        plan_samples = ThicknessStats.of(planned[n_vertices:], q_d, tol)
        plan_vertices = ThicknessStats.of(planned[:n_vertices], q_d, tol)
        thickness: dict = {"planned": plan_samples.to_json()}
        if film is not None:  # a simulator laid paint: next to the plan
            difference = film[:n_vertices] - planned[:n_vertices]
            thickness = {
                "simulated": ThicknessStats.of(film[n_vertices:], q_d, tol).to_json(),
                "planned": plan_samples.to_json(),
                "simulated_vertices": ThicknessStats.of(film[:n_vertices], q_d, tol).to_json(),
                "planned_vertices": plan_vertices.to_json(),
                "vertex_difference_um": {
                    "mean": float(difference.mean()),
                    "max_abs": float(np.abs(difference).max()),
                },
            }
        simulated_s = summary.cycles * summary.control_period_s
        report = {
            "cell": cfg.identity(),
            "robot": desc.robot_id.to_dict(),
            "backend": backend.name,
            "hardware": {role: d.model_dump(mode="json") for role, d in devices.items()},
            **(
                {"simulated": {role: o.model_dump(mode="json") for role, o in simulated.items()}}
                if simulated
                else {}
            ),
            "drivers": drivers_report,
            "completed": summary.completed,
            "stop_reason": summary.stop_reason,
            "faults": summary.faults,
            "cycle_time_s": summary.duration_s,
            "planned_cycle_time_s": traj.duration_s,
            "control_period_s": summary.control_period_s,
            "cycles": summary.cycles,
            "wall_s": summary.wall_s,
            "real_time_factor": simulated_s / max(summary.wall_s, 1e-9),
            "max_following_error_rad": dict(
                zip(traj.joint_names, summary.max_following_error_rad, strict=True)
            ),
            "drive_tracking": tracking,
            "valve_on_time_s": {
                "planned": summary.valve_planned_open_s,
                "commanded": summary.valve_commanded_open_s,
                "reported": summary.valve_reported_open_s,
                "paint_flowing_simulated": spray_time,
            },
            "thickness_um": thickness,
            "paint": _paint_use(
                cfg, traj, workpiece, points, deposition, planned, film, spray_time
            ),
            "executor": summary.to_json(),
            "seconds": {k: round(v, 3) for k, v in seconds.items()},
        }
        _plot_run(out, traj, workpiece, points, film, q_d, tol, summary)
        written = {p.name for p in out.iterdir() if not p.name.startswith(".")}
        report["files"] = sorted(written | {"run.json"})
        write_json_atomic(out / "run.json", report)
    return RunResult(summary, report, out)


def _plan_it(cfg: Scenario) -> str:
    return f"plan this cell (`spraystack plan {cfg.source.label}`) or pass its own plan"


def refuse_another_cells_plan(traj: TrajectoryFile, cfg: Scenario, path: Path) -> None:
    """Before anything reads the plan's samples or film points: it must be this cell's —
    its name, its part and the robot's base pose as the plan recorded them (one line,
    exit 2). A plan of another part would index that part's points into this one's mesh;
    one from another base pose would paint beside the part."""
    planning = traj.planning
    mine = {"cell": cfg.cell.name, "part": str(cfg.workpiece.mesh)}
    theirs = {"cell": traj.cell.get("name"), "part": planning.get("part")}
    differ = [k for k in mine if theirs[k] is not None and not _same(k, theirs[k], mine[k])]
    if differ:
        told = ", ".join(f"{k} {theirs[k]!r}" for k in differ)
        here = ", ".join(f"{k} {mine[k]!r}" for k in differ)
        raise ConfigError(
            f"{path}: a plan of another cell: planned for {told}, not this cell's {here}; "
            + _plan_it(cfg)
        )
    pose = planning.get("base_pose")
    want = cfg.robot.base_pose.as_dict()
    if isinstance(pose, dict) and not all(
        np.allclose(np.asarray(pose.get(k, np.nan), float), want[k], atol=1e-6)
        for k in ("xyz", "rpy_deg")
    ):
        raise ConfigError(
            f"{path}: planned with the robot at xyz {list(pose.get('xyz'))} m, rpy "
            f"{list(pose.get('rpy_deg'))}°; this cell stands it at xyz {list(want['xyz'])} m, "
            f"rpy {list(want['rpy_deg'])}°; " + _plan_it(cfg)
        )


def _same(key: str, a, b) -> bool:
    """Equal, or (a part) the same file content at another path."""
    if a == b:
        return True
    pa, pb = Path(str(a)), Path(str(b))
    return key == "part" and pa.is_file() and pb.is_file() and pa.read_bytes() == pb.read_bytes()


def refuse_points_off_the_part(points: FilmPoints, mesh, cfg: Scenario, path: Path) -> None:
    """The saved film points must belong to the part as this cell places it (its vertices,
    and the gauge points on its surface): the same file in other units or another pose is
    another part to the plan."""
    import trimesh

    n_vertices, n_faces = len(mesh.vertices), len(mesh.faces)
    if (points.n_vertices and int(np.max(points.vertex_ids)) >= n_vertices) or (
        len(points.painted_faces) and int(np.max(points.painted_faces)) >= n_faces
    ):
        why = f"its film points name vertices and faces this part's {n_vertices} and {n_faces} lack"
    else:
        if not len(points.sample_points):
            return
        _, dist, _ = trimesh.proximity.closest_point(mesh, points.sample_points)
        off = float(np.max(dist))
        if off <= 1e-3:
            return
        why = (
            f"its gauge points lie up to {off * 1e3:.0f} mm off this part's surface: other "
            "units or another workpiece.pose"
        )
    raise ConfigError(
        f"{path}: planned for another part than this cell's {cfg.workpiece.mesh} as placed "
        f"here ({why}); " + _plan_it(cfg)
    )


def _paint_use(cfg, traj, workpiece, points, deposition, planned, film, spray_time) -> dict:
    """Paint on the part against paint sprayed (transfer efficiency), for the plan and for
    what the simulated gun laid: film volume from the painted vertices, each standing for a
    third of its painted faces (1 µm over 1 m² is 1 mL); sprayed = flow x paint time."""
    mesh = workpiece.mesh
    faces = np.asarray(points.painted_faces, int)
    share = np.zeros(len(mesh.vertices))
    np.add.at(
        share, np.asarray(mesh.faces)[faces].ravel(), np.repeat(mesh.area_faces[faces] / 3, 3)
    )
    area = share[points.vertex_ids]
    flow = deposition.flow_um_m2_s()
    solids = cfg.coating.volume_solids

    def use(film_um, paint_s):
        sprayed = flow * paint_s
        on_part = float(np.dot(area, film_um[: points.n_vertices]))
        return {
            "film_on_part_ml": on_part,
            "film_sprayed_ml": sprayed,
            "transfer_efficiency": on_part / sprayed if sprayed > 0 else 0.0,
            "paint_used_ml": sprayed / solids,
        }

    # the planned paint time: each open command + its delay to each close command + its delay
    flowing = paint_flow(traj.time_s, traj.valve_events, traj.valve_delays)
    planned_s = float(np.count_nonzero(flowing)) * traj.control_period_s
    out = {"planned": use(planned, planned_s), "volume_solids": solids}
    if film is not None and spray_time is not None:
        out["simulated"] = use(film, spray_time)
    return out


def _approach_check(model, clearance_m: float):
    """The slow approach move gets the same swept-clearance check as a planned trajectory."""
    from stack.motion.kinematics import swept_clearance

    def check(path: np.ndarray) -> str | None:
        c = swept_clearance(model, np.arange(len(path), dtype=float), path, required_m=clearance_m)
        if c.min_clearance_m >= clearance_m:
            return None
        a, b = c.pair
        return f"it brings {a} within {c.min_clearance_m * 1e3:.1f} mm of {b}"

    return check


def _plot_run(out, traj, workpiece, points, film_um, q_d, tol, summary) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from stack.io import save_figure_atomic
    from stack.surface.coating import plot_thickness_map

    mesh = workpiece.mesh
    if film_um is not None:
        film = np.zeros(len(mesh.vertices))
        film[points.vertex_ids] = film_um[: points.n_vertices]
        plot_thickness_map(
            mesh,
            points.painted_faces,
            film,
            q_d,
            tol,
            out / "thickness_simulated.png",
            title=f"{workpiece.name}: film deposited by the simulated cell",
        )
    log = np.genfromtxt(
        out / "execution_log.csv", delimiter=",", names=True, dtype=None, encoding="utf-8"
    )
    fig, ax = plt.subplots(figsize=(11, 4))
    if log.size > 1:
        run = log[log["phase"] == "run"]
        for name in traj.joint_names:
            # the measurement read in cycle k answers the set-point written in cycle k - 1
            err = np.degrees(np.abs(run[f"cmd_{name}"][:-1] - run[f"meas_{name}"][1:]))
            ax.plot(run["time_s"][1:], np.maximum(err, 1e-6), lw=0.7, label=name)
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("|commanded − measured| (deg)")
    state = "completed" if summary.completed else f"stopped: {summary.stop_reason}"
    ax.set_title(f"following error per joint ({state})")
    ax.legend(fontsize=7, ncol=3)
    fig.tight_layout()
    save_figure_atomic(
        out / "following_error.png", lambda tmp, fmt: fig.savefig(tmp, format=fmt, dpi=100)
    )
    plt.close(fig)
