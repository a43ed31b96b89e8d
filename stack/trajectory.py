"""The trajectory artefact: what ``spraystack plan`` hands to the executor.

Format ``spray-stack-trajectory``, version :data:`FORMAT_VERSION` — one ``.npz`` file
(NumPy zip, loadable without pickle) holding:

* ``header``: a JSON document (UTF-8 string) with ``format``, ``format_version``,
  ``robot`` {``name``, ``urdf_sha256``}, ``cell`` (free mapping from the planner, e.g.
  name and config hash), ``joint_names``, ``control_period_s``, ``samples``,
  ``duration_s``, ``valve_events`` [{``time_s``, ``open``, ``stroke``,
  ``paint_edge_time_s``}], ``planning`` (free mapping of planning parameters),
  ``created_utc`` and ``units``;
* ``time_s`` (K,), ``q`` (K, n) rad, ``qd`` (K, n) rad/s, ``valve_open`` (K,) uint8 —
  samples at the control period (sample k at k * control_period_s).

Next to it, ``trajectory.csv`` with header ``time_s,<joint names...>,valve_open``
(radians, valve 0/1) for tools outside Python. Both files are written atomically
(temporary file in the same folder + ``os.replace``), so a reader never sees a partial file.

Compatibility rule: a reader accepts files of its own and older versions and refuses newer
ones; the robot a file was planned for must match the robot it is loaded for (name and URDF
hash).
"""

from __future__ import annotations

import datetime as _dt
import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from stack.errors import SprayStackError
from stack.io import write_stream_atomic
from stack.robot import RobotId

FORMAT_NAME = "spray-stack-trajectory"
FORMAT_VERSION = 1
NPZ_NAME = "trajectory.npz"
CSV_NAME = "trajectory.csv"


@dataclass
class TrajectoryFile:
    """A loaded (or to-be-written) trajectory artefact."""

    robot: RobotId
    joint_names: tuple[str, ...]
    control_period_s: float
    time_s: np.ndarray  # (K,)
    q: np.ndarray  # (K, n)
    qd: np.ndarray  # (K, n)
    valve_open: np.ndarray  # (K,) bool
    valve_events: list[dict] = field(default_factory=list)
    cell: dict = field(default_factory=dict)
    planning: dict = field(default_factory=dict)
    format_version: int = FORMAT_VERSION
    created_utc: str = ""

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1]) if len(self.time_s) else 0.0

    def header(self) -> dict:
        return {
            "format": FORMAT_NAME,
            "format_version": self.format_version,
            "robot": self.robot.to_dict(),
            "cell": self.cell,
            "joint_names": list(self.joint_names),
            "control_period_s": self.control_period_s,
            "samples": int(len(self.time_s)),
            "duration_s": self.duration_s,
            "valve_events": self.valve_events,
            "planning": self.planning,
            "created_utc": self.created_utc,
            "units": {"time": "s", "q": "rad", "qd": "rad/s", "valve_open": "0/1"},
        }


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    return obj


def from_timed(
    timed, robot_id: RobotId, cell: dict | None = None, planning: dict | None = None
) -> TrajectoryFile:
    """Artefact from a :class:`stack.timing.TimedTrajectory`."""
    return TrajectoryFile(
        robot=robot_id,
        joint_names=tuple(timed.joint_names),
        control_period_s=float(timed.control_period_s),
        time_s=np.asarray(timed.time_s, float),
        q=np.asarray(timed.q, float),
        qd=np.asarray(timed.qd, float),
        valve_open=np.asarray(timed.valve_open, bool),
        valve_events=[e.to_dict() for e in timed.valve_events],
        cell=dict(cell or {}),
        planning=dict(planning or {}),
    )


def write_trajectory(out_dir: str | Path, traj: TrajectoryFile) -> tuple[Path, Path]:
    """Write ``trajectory.npz`` and ``trajectory.csv`` into ``out_dir`` atomically."""
    out = Path(out_dir)
    n = len(traj.joint_names)
    K = len(traj.time_s)
    if traj.q.shape != (K, n) or traj.qd.shape != (K, n) or traj.valve_open.shape != (K,):
        raise SprayStackError(
            f"trajectory arrays disagree: {K} samples, {n} joints, q {traj.q.shape}, "
            f"qd {traj.qd.shape}, valve_open {traj.valve_open.shape}"
        )
    if not traj.created_utc:
        traj.created_utc = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    header = json.dumps(_jsonable(traj.header()), indent=1, allow_nan=False)

    def write_npz(fh):
        np.savez_compressed(
            fh,
            header=np.array(header),
            time_s=traj.time_s,
            q=traj.q,
            qd=traj.qd,
            valve_open=traj.valve_open.astype(np.uint8),
        )

    def write_csv(fh):
        buf = io.StringIO()
        buf.write(",".join(["time_s", *traj.joint_names, "valve_open"]) + "\n")
        data = np.column_stack([traj.time_s, traj.q, traj.valve_open.astype(float)])
        fmt = ["%.6f"] + ["%.9f"] * n + ["%d"]
        np.savetxt(buf, data, fmt=fmt, delimiter=",")
        fh.write(buf.getvalue().encode())

    npz_path, csv_path = out / NPZ_NAME, out / CSV_NAME
    write_stream_atomic(npz_path, write_npz)
    write_stream_atomic(csv_path, write_csv)
    return npz_path, csv_path


def load_trajectory(
    path: str | Path, robot: Any = None, cell: dict | None = None
) -> TrajectoryFile:
    """Load an artefact (the ``.npz`` or its folder).

    ``robot`` (a RobotId, RobotModel or RobotDescription): refuse a file planned for another
    robot. ``cell``: if given, every key in it must match the file's cell entry. Errors are
    one-line :class:`SprayStackError`.
    """
    p = Path(path)
    if p.is_dir():
        p = p / NPZ_NAME
    if not p.is_file():
        raise SprayStackError(f"trajectory file not found: {p}")
    try:
        with np.load(p, allow_pickle=False) as z:
            header = json.loads(str(z["header"]))
            arrays = {k: z[k] for k in ("time_s", "q", "qd", "valve_open")}
    except (OSError, ValueError, KeyError, json.JSONDecodeError) as exc:
        raise SprayStackError(f"{p}: not a spray-stack trajectory file ({exc})") from exc
    if header.get("format") != FORMAT_NAME:
        raise SprayStackError(
            f"{p}: not a spray-stack trajectory file (format {header.get('format')!r})"
        )
    version = header.get("format_version")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise SprayStackError(
            f"{p}: trajectory format version {version} is newer than this spray-stack "
            f"supports ({FORMAT_VERSION}); upgrade spray-stack"
        )
    file_robot = RobotId(header["robot"]["name"], header["robot"]["urdf_sha256"])
    if robot is not None:
        want = robot if isinstance(robot, RobotId) else robot.robot_id
        if want.name != file_robot.name:
            raise SprayStackError(f"{p}: planned for robot '{file_robot.name}', not '{want.name}'")
        if want.urdf_sha256 != file_robot.urdf_sha256:
            raise SprayStackError(
                f"{p}: planned for a different '{want.name}' model (URDF sha256 "
                f"{file_robot.urdf_sha256[:12]}, loaded {want.urdf_sha256[:12]}); re-plan"
            )
    if cell:
        file_cell = header.get("cell", {})
        for k, v in cell.items():
            if file_cell.get(k) != v:
                raise SprayStackError(f"{p}: planned for cell {k}={file_cell.get(k)!r}, not {v!r}")
    return TrajectoryFile(
        robot=file_robot,
        joint_names=tuple(header["joint_names"]),
        control_period_s=float(header["control_period_s"]),
        time_s=arrays["time_s"],
        q=arrays["q"],
        qd=arrays["qd"],
        valve_open=arrays["valve_open"].astype(bool),
        valve_events=list(header.get("valve_events", [])),
        cell=dict(header.get("cell", {})),
        planning=dict(header.get("planning", {})),
        format_version=version,
        created_utc=str(header.get("created_utc", "")),
    )
