"""`spraystack place`: search a base pose from which `plan` accepts the cell, and write it.

The search is a motion algorithm (:mod:`stack.motion.place`); this job hands it the part's
strokes, the cell's own base pose and the plan itself as the final check
(:func:`stack.jobs.plan.plan_cell` on the cell with that base pose), so "found" means
`spraystack plan` accepts the written cell. Outputs: ``cell.yaml`` (the user's config with
the base pose), ``place.json``, ``reachability.png``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stack.errors import PlanningError
from stack.jobs.paths import PathsResult, plan_paths
from stack.jobs.plan import PlanResult, plan_cell
from stack.motion.place import BasePose, PlaceResult, PlanCheck, search_base_pose
from stack.scenario import Scenario
from stack.surface.options import Pose


@dataclass
class Placement:
    """What `place` found: the search's verdict, the part it searched for and, when `plan`
    accepted the best base pose, that plan."""

    search: PlaceResult
    paths: PathsResult
    plan: PlanResult | None = None

    @property
    def found(self) -> bool:
        return self.search.found

    @property
    def message(self) -> str:
        return self.search.message


def with_base_pose(cfg: Scenario, pose: BasePose) -> Scenario:
    """The scenario with the robot standing at ``pose``."""
    d = pose.as_dict()
    base = Pose(xyz=tuple(d["xyz"]), rpy_deg=tuple(d["rpy_deg"]))
    return cfg.model_copy(update={"robot": cfg.robot.model_copy(update={"base_pose": base})})


def place_robot(cfg: Scenario, progress: bool = False, paths=None) -> Placement:
    """Search the base pose (see :mod:`stack.motion.place`); every finalist is planned by
    `plan`'s own chain, with the timing, so the accepted one has its cycle time."""
    import time

    from stack.motion.robot import build_robot_model, load_robot_description

    t0 = time.perf_counter()
    if paths is None:
        paths = plan_paths(cfg, progress=False)
    seconds_paths = time.perf_counter() - t0
    desc = load_robot_description(cfg.robot.robot_yaml())
    model = build_robot_model(desc, workpiece=paths.workpiece.mesh, movable_environment=True)
    plans: dict[BasePose, PlanResult] = {}

    def verify(pose: BasePose) -> PlanCheck:
        try:
            plan = plan_cell(with_base_pose(cfg, pose), progress=progress)
        except PlanningError as exc:
            return PlanCheck(False, str(exc).splitlines()[0])
        plans[pose] = plan
        on = np.asarray(plan.gun_path.stroke_id) >= 0  # the part's poses
        timing = plan.timed.report
        return PlanCheck(
            True,
            cycle_time_s=float(timing.cycle_time_s),
            slowed_strokes=len(timing.speed_issues),
            points=np.asarray(plan.gun_path.points)[on],
            stroke_of=np.asarray(plan.gun_path.stroke_id)[on],
            reached=np.asarray(plan.joint_path.success, bool)[on],
        )

    result = search_base_pose(
        model,
        paths.strokes,
        np.asarray(paths.workpiece.mesh.vertices),
        cfg.planner.ik,
        cfg.robot.place,
        BasePose.of(cfg.robot.base_pose.as_dict()),
        verify,
        progress=progress,
    )
    result.seconds = {"paths": seconds_paths, **result.seconds}
    return Placement(result, paths, plans.get(result.best.pose) if result.found else None)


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


def plot_reachability(placement: Placement, path: Path) -> None:
    """Top view of the part: poses reached / not reached from the best base pose; title
    and legend outside the points."""
    import textwrap

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from stack.io import save_figure_atomic

    result, workpiece = placement.search, placement.paths.workpiece
    mesh = workpiece.mesh
    on = result.stroke_of >= 0  # stroke poses (air moves are not over the part)
    surf = result.points[on]
    ok = result.reached[on]
    fig, ax = plt.subplots(figsize=(10, 7))
    ax.tripcolor(
        mesh.vertices[:, 0],
        mesh.vertices[:, 1],
        mesh.faces,
        np.ones(len(mesh.faces)),  # the part in light grey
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
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, borderaxespad=0)
    verdict = "plan accepts it" if result.found else "no pose plan accepts"
    title = (
        f"{workpiece.name}: {100 * ok.mean():.1f} % of stroke poses reached ({result.checked_by}) "
        f"from a {b.mount} base at {b.as_dict()['xyz']} m, yaw {b.yaw_deg:.0f}° — {verdict}"
    )
    ax.set_title("\n".join(textwrap.wrap(title, 70)), fontsize=10)
    fig.tight_layout()
    save_figure_atomic(path, lambda tmp, fmt: fig.savefig(tmp, format=fmt, dpi=110))
    plt.close(fig)


def write_place_outputs(placement: Placement, cfg_path: Path, out: Path) -> dict:
    from stack.io import write_json_atomic, write_text_atomic

    result = placement.search
    report = result.to_dict()
    write_text_atomic(out / "cell.yaml", placed_config(cfg_path, result.best.pose, result.message))
    plot_reachability(placement, out / "reachability.png")
    report["files"] = ["cell.yaml", "place.json", "reachability.png"]
    write_json_atomic(out / "place.json", report)
    return report
