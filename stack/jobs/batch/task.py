"""One part of a batch, as it runs on a Dask worker: paths → optional place → plan.

What travels to the worker is a :class:`PartTask` (the part's cell as one mapping, every
path absolute) and the bytes of the files its plan reads; what comes back is a
:class:`PartOutcome` with the plan's files as bytes. The worker never writes into the
batch's output directory (it may not see it): the client does, so a LocalCluster and a
cluster of other machines take the same path.

A part that cannot be planned is an outcome, not an exception: the batch goes on.
"""

from __future__ import annotations

import os
import socket
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from stack.errors import PlanningError, SprayStackError
from stack.jobs.limits import MIN_IN_TOLERANCE_PERCENT


@dataclass(frozen=True)
class CarriedFile:
    """A file the part's plan reads: where the catalogue names it and its content hash."""

    path: str
    sha256: str


@dataclass(frozen=True)
class PartTask:
    name: str
    label: str  # how the part's errors begin: "catalogue.yaml: parts.2 (bracket)"
    cell: dict
    files: tuple[CarriedFile, ...]
    input_sha256: str
    place: bool = False
    min_in_tolerance: float = MIN_IN_TOLERANCE_PERCENT
    strict: bool = False


@dataclass
class PartOutcome:
    name: str
    status: str  # "planned" or "failed"
    reason: str = ""  # why it failed, one line
    report: dict | None = None
    files: dict[str, bytes] = field(default_factory=dict)  # the plan output, by file name
    thumbnail: bytes | None = None  # the thickness map, a quarter size (PNG)
    seconds: float = 0.0  # wall time on the worker
    worker: str = ""  # host:pid


def worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def local_cell(task: PartTask, payloads: dict[str, bytes], folder: Path) -> tuple[dict, bool]:
    """The part's cell with each carried file at a path this worker can read: the
    catalogue's own path where this machine sees the same content there (one machine, or a
    shared file system), else a copy of the carried bytes in ``folder``. Also whether any
    copy was needed."""
    from stack.scenario.catalogue import file_sha256

    moved: dict[str, str] = {}
    for f in task.files:
        if os.path.isfile(f.path) and file_sha256(f.path) == f.sha256:
            continue
        data = payloads[f.path]
        copy = folder / f.sha256[:16] / Path(f.path).name
        copy.parent.mkdir(parents=True, exist_ok=True)
        copy.write_bytes(data)
        moved[f.path] = str(copy)
    if not moved:
        return task.cell, False
    cell = {**task.cell}
    wp = dict(cell.get("workpiece") or {})
    if wp.get("mesh") in moved:
        wp["mesh"] = moved[wp["mesh"]]
        cell["workpiece"] = wp
    paint = dict(cell.get("paint") or {})
    stripe = dict(paint.get("stripe") or {})
    if stripe.get("file") in moved:
        stripe["file"] = moved[stripe["file"]]
        cell["paint"] = {**paint, "stripe": stripe}
    return cell, True


def _placed(cfg, task: PartTask) -> tuple[object, object, dict]:
    """The cell with the base pose `spraystack place` finds for the part, and the plan
    `place` made there (it plans every finalist with `plan`'s own chain)."""
    from stack.jobs.place import place_robot, with_base_pose

    placement = place_robot(cfg)
    if not placement.found:
        raise PlanningError(f"place: {placement.message}")
    best = placement.search.best.pose
    pose = {k: [float(x) for x in v] for k, v in best.as_dict().items()}
    placed = with_base_pose(cfg, best)
    return (
        placed,
        placement.plan,
        {"base_pose": pose, "mount": best.mount, "message": placement.message},
    )


def import_planner() -> float:
    """Import what a plan needs (Drake, trimesh, the stages): seconds it took, all but
    nothing after a worker's first part. Kept out of the parts' plan times."""
    t0 = time.perf_counter()
    import matplotlib.pyplot  # noqa: F401
    import pydrake.multibody.inverse_kinematics  # noqa: F401
    import pydrake.multibody.plant  # noqa: F401
    import pydrake.solvers  # noqa: F401

    import stack.jobs.place  # noqa: F401
    import stack.jobs.plan  # noqa: F401
    import stack.motion.kinematics  # noqa: F401
    import stack.motion.robot  # noqa: F401
    import stack.motion.timing  # noqa: F401
    import stack.ttoi  # noqa: F401

    return time.perf_counter() - t0


def plan_part(task: PartTask, payloads: dict[str, bytes]) -> PartOutcome:
    """Plan one part and return its plan output as bytes (see the module doc)."""
    began = time.time()  # wall clock: the workers' timelines line up in the summary
    imports = import_planner()

    from stack.io import write_json_atomic
    from stack.jobs.batch.summary import thumbnail_png
    from stack.jobs.plan import plan_cell, plan_warnings, write_plan_outputs
    from stack.scenario import Scenario, parse_scenario

    t0, c0 = time.perf_counter(), time.thread_time()
    outcome = PartOutcome(task.name, "failed", worker=worker_id())
    with (
        tempfile.TemporaryDirectory(prefix="spraystack-batch-") as tmp,
        warnings.catch_warnings(),  # what a part's plan should say is in its report's notes
    ):
        warnings.simplefilter("ignore")
        try:
            cell, copied = local_cell(task, payloads, Path(tmp))
            cfg = parse_scenario(cell, task.label, None, Scenario)
            place, result = None, None
            if task.place:
                cfg, result, place = _placed(cfg, task)
            if result is None:
                result = plan_cell(cfg)
            seconds, cpu_seconds = time.perf_counter() - t0, time.thread_time() - c0
            flaws = plan_warnings(result.report(), cfg, task.min_in_tolerance)
            if task.strict and flaws:
                more = f" (and {len(flaws) - 1} more)" if len(flaws) > 1 else ""
                raise PlanningError(f"{flaws[0]}{more}; --strict")
            out = Path(tmp) / "plan"
            out.mkdir()
            report = write_plan_outputs(result, out, flaws)
            report["batch"] = {
                "part": task.name,
                "input_sha256": task.input_sha256,
                "worker": outcome.worker,
                "plan_seconds": round(seconds, 3),  # paths (+ place) + plan
                "plan_cpu_seconds": round(cpu_seconds, 3),  # of the thread that planned
                "output_seconds": round(time.perf_counter() - t0 - seconds, 3),  # the files
                "import_seconds": round(imports, 3),  # a worker's first part imports Drake
                "began_unix_s": round(began, 3),
                "carried_files": copied,  # planned from copies sent to the worker
                "base_pose": {k: list(v) for k, v in cfg.robot.base_pose.as_dict().items()},
                "place": place,  # what `spraystack place` found (--place)
            }
            write_json_atomic(out / "report.json", report)
            outcome.files = {p.name: p.read_bytes() for p in sorted(out.iterdir())}
            outcome.thumbnail = thumbnail_png(out / "thickness_map.png")
            outcome.status, outcome.report = "planned", report
        except SprayStackError as exc:
            outcome.reason = _line(str(exc))
        except MemoryError:
            outcome.reason = "out of memory on the worker"
        except Exception as exc:  # a bug in one part must not end the batch
            outcome.reason = _line(f"internal error ({type(exc).__name__}): {exc}")
    outcome.seconds = time.perf_counter() - t0
    return outcome


def _line(text: str) -> str:
    return " ".join(text.split())
