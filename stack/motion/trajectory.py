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
import json
import math
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from stack.errors import ConfigError, SprayStackError
from stack.io import write_stream_atomic
from stack.motion.robot import RobotId

FORMAT_NAME = "spray-stack-trajectory"
FORMAT_VERSION = 1
NPZ_NAME = "trajectory.npz"
CSV_NAME = "trajectory.csv"


@dataclass(frozen=True)
class ValveEvent:
    """Valve command: ``open`` at ``time_s`` (already advanced by the valve delay).

    Also readable as a mapping (``event["open"]``), the form scripts saw in earlier files."""

    time_s: float
    open: bool
    stroke: int
    paint_edge_time_s: float  # when the gun reaches the paint edge this command is for

    def to_dict(self) -> dict:
        return {
            "time_s": self.time_s,
            "open": self.open,
            "stroke": self.stroke,
            "paint_edge_time_s": self.paint_edge_time_s,
        }

    def __getitem__(self, key: str):
        if key not in self.__dataclass_fields__:
            raise KeyError(key)
        return getattr(self, key)

    @classmethod
    def of(cls, value: ValveEvent | dict) -> ValveEvent:
        if isinstance(value, ValveEvent):
            return value
        return cls(
            float(value["time_s"]),
            bool(value["open"]),
            int(value.get("stroke", -1)),
            float(value.get("paint_edge_time_s", value["time_s"])),
        )


def valve_command(times: np.ndarray, events: list[ValveEvent]) -> np.ndarray:
    """The valve command (True: open) at each of ``times``, from open/close event pairs
    sorted by time: open from an open event up to (not including) its close."""
    opens = [e.open for e in events]
    if opens != [True, False] * (len(events) // 2) or len(events) % 2:
        k = next((i for i, o in enumerate(opens) if o != (i % 2 == 0)), len(events))
        raise ConfigError(
            f"valve event {k}: the events must alternate open, close (an open with no close, "
            "or a close with no open)"
        )
    times = np.asarray(times, float)
    valve = np.zeros(len(times), bool)
    for e_open, e_close in zip(events[0::2], events[1::2], strict=True):
        valve |= (times >= e_open.time_s) & (times < e_close.time_s)
    return valve


@dataclass(frozen=True)
class ValveDelays:
    """The gun's command-to-spray delays the plan was made for (s), resolved once at
    planning (the gun spec, or ``planner.timing`` overrides) and stored in the file."""

    open_s: float = 0.0
    close_s: float = 0.0

    def to_dict(self) -> dict:
        return {"open_s": self.open_s, "close_s": self.close_s}

    @classmethod
    def resolve(cls, gun, open_s: float | None = None, close_s: float | None = None):
        """The one rule for a valve's delays: an override where given, else the gun spec
        (planning overrides them in ``planner.timing``; a simulated valve in its options)."""
        return cls(
            float(gun.valve_open_delay_s if open_s is None else open_s),
            float(gun.valve_close_delay_s if close_s is None else close_s),
        )

    @classmethod
    def of(cls, value) -> ValveDelays:
        """From ValveDelays or a gun spec (``valve_open_delay_s`` / ``valve_close_delay_s``)."""
        if isinstance(value, ValveDelays):
            return value
        return cls(float(value.valve_open_delay_s), float(value.valve_close_delay_s))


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
    valve_events: list[ValveEvent] = field(default_factory=list)
    cell: dict = field(default_factory=dict)
    planning: dict = field(default_factory=dict)
    format_version: int = FORMAT_VERSION
    created_utc: str = ""
    valve_delays: ValveDelays | None = None  # None: read from ``planning`` (older files)

    def __post_init__(self) -> None:
        self.valve_events = [ValveEvent.of(e) for e in self.valve_events]
        if self.valve_delays is None:
            self.valve_delays = ValveDelays(
                float(self.planning.get("valve_open_delay_s", 0.0)),
                float(self.planning.get("valve_close_delay_s", 0.0)),
            )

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
            "valve_events": [e.to_dict() for e in self.valve_events],
            "valve_delays": self.valve_delays.to_dict(),
            "planning": {
                **self.planning,  # the delays also under their earlier keys, for scripts
                "valve_open_delay_s": self.valve_delays.open_s,
                "valve_close_delay_s": self.valve_delays.close_s,
            },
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
    """Artefact from a :class:`stack.motion.timing.TimedTrajectory`."""
    return TrajectoryFile(
        robot=robot_id,
        joint_names=tuple(timed.joint_names),
        control_period_s=float(timed.control_period_s),
        time_s=np.asarray(timed.time_s, float),
        q=np.asarray(timed.q, float),
        qd=np.asarray(timed.qd, float),
        valve_open=np.asarray(timed.valve_open, bool),
        valve_events=list(timed.valve_events),
        cell=dict(cell or {}),
        planning=dict(planning or {}),
        valve_delays=getattr(timed, "valve_delays", None),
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
        head = ",".join(["time_s", *traj.joint_names, "valve_open"]) + "\n"
        data = np.column_stack([traj.time_s, traj.q, traj.valve_open.astype(float)])
        row = ",".join(["%.6f"] + ["%.9f"] * n + ["%d"]) + "\n"
        # one formatting pass over all samples (np.savetxt formats row by row, 3x slower)
        fh.write((head + (row * len(data)) % tuple(data.ravel())).encode())

    npz_path, csv_path = out / NPZ_NAME, out / CSV_NAME
    write_stream_atomic(npz_path, write_npz)
    write_stream_atomic(csv_path, write_csv)
    return npz_path, csv_path


def load_trajectory(
    path: str | Path, robot: Any = None, cell: dict | None = None
) -> TrajectoryFile:
    """Load and validate an artefact (the ``.npz`` or its folder).

    The file is not trusted: header entries (``robot``, ``joint_names``, ``control_period_s``
    required; ``cell``, ``planning``, ``valve_events``, ``samples``, ``created_utc`` typed if
    present), array dtypes and shapes (``time_s`` (N,), ``q`` / ``qd`` (N, n), ``valve_open``
    (N,) 0/1, N >= 2, n = len(joint_names)), the time grid (sample k at k * control_period_s),
    finite q / qd and a closed valve at the first and last sample are checked.

    ``robot`` (a RobotId, RobotModel or RobotDescription): refuse a file planned for another
    robot; with a RobotModel / RobotDescription also refuse other joints, |qd| over the
    velocity limits (+1 %) and set-point jumps (|q[k+1] - q[k]| > 1.5 x v_max x period).
    ``cell``: if given, every key in it must match the file's cell entry. Errors are
    one-line :class:`SprayStackError` naming the file.
    """
    p = Path(path)
    if p.is_dir():
        p = p / NPZ_NAME
    if not p.is_file():
        raise SprayStackError(f"trajectory file not found: {p}")
    header, arrays = _read_npz(p)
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
    _check_header(p, header)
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
    _check_arrays(f"{p}: ", header, arrays)
    traj = TrajectoryFile(
        robot=file_robot,
        joint_names=tuple(header["joint_names"]),
        control_period_s=float(header["control_period_s"]),
        time_s=np.asarray(arrays["time_s"], float),
        q=np.asarray(arrays["q"], float),
        qd=np.asarray(arrays["qd"], float),
        valve_open=arrays["valve_open"].astype(bool),
        valve_events=list(header.get("valve_events", [])),
        cell=dict(header.get("cell", {})),
        planning=dict(header.get("planning", {})),
        format_version=version,
        created_utc=str(header.get("created_utc", "")),
        valve_delays=_valve_delays(header),
    )
    if robot is not None and getattr(robot, "velocity_limits", None) is not None:
        _check_limits(f"{p}: ", traj, robot)
    return traj


def _valve_delays(header: dict) -> ValveDelays:
    d = header.get("valve_delays")
    if isinstance(d, dict):
        return ValveDelays(float(d.get("open_s", 0.0)), float(d.get("close_s", 0.0)))
    planning = header.get("planning", {})
    return ValveDelays(
        float(planning.get("valve_open_delay_s", 0.0)),
        float(planning.get("valve_close_delay_s", 0.0)),
    )


_ARRAYS = ("time_s", "q", "qd", "valve_open")
_ARRAY_KINDS = "biuf"  # bool, signed / unsigned integer, float
_VELOCITY_MARGIN = 1.01  # |qd| may exceed the robot's limit by 1 % (rounding, re-timing)
_JUMP_FACTOR = 1.5  # |q[k+1] - q[k]| may reach 1.5 x v_max x period before it is a jump


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _read_npz(p: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """Header and arrays of ``p``; any damage is a one-line error naming the file."""
    try:
        z = np.load(p, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise SprayStackError(
                f"{p}: not a spray-stack trajectory file (a single .npy array, not .npz)"
            )
        with z:
            missing = [k for k in ("header", *_ARRAYS) if k not in z.files]
            if missing:
                raise SprayStackError(
                    f"{p}: not a complete spray-stack trajectory file (missing "
                    f"{', '.join(missing)}; has {', '.join(sorted(z.files)) or 'nothing'})"
                )
            raw = z["header"]
            arrays = {k: z[k] for k in _ARRAYS}
    except SprayStackError:
        raise
    except (  # damaged zip / member: each library raises its own kind
        OSError,
        ValueError,
        EOFError,
        KeyError,
        RuntimeError,
        MemoryError,
        zipfile.BadZipFile,
        zlib.error,
    ) as exc:
        raise SprayStackError(
            f"{p}: not a spray-stack trajectory file or damaged "
            f"({type(exc).__name__}: {_one_line(exc)})"
        ) from exc
    if raw.shape != () or raw.dtype.kind != "U":
        raise SprayStackError(
            f"{p}: trajectory header must be a JSON string, got a {raw.dtype} array "
            f"of shape {raw.shape}"
        )
    try:
        header = json.loads(str(raw))
    except ValueError as exc:
        raise SprayStackError(
            f"{p}: trajectory header is not valid JSON ({_one_line(exc)})"
        ) from exc
    if not isinstance(header, dict):
        raise SprayStackError(f"{p}: trajectory header must be a JSON object")
    return header, arrays


def _check_header(p: Path, header: dict) -> None:
    """Types of the header entries the loader and its callers use (format and version are
    checked before)."""

    def bad(key: str, want: str) -> SprayStackError:
        if key not in header:
            return SprayStackError(f"{p}: trajectory header has no '{key}' ({want})")
        got = _one_line(repr(header[key]))
        got = got if len(got) <= 60 else got[:57] + "..."
        return SprayStackError(f"{p}: trajectory header '{key}' must be {want}, got {got}")

    rob = header.get("robot")
    if not (
        isinstance(rob, dict)
        and isinstance(rob.get("name"), str)
        and rob["name"].isprintable()
        and rob["name"]
        and isinstance(rob.get("urdf_sha256"), str)
    ):
        raise bad("robot", "a mapping with string 'name' and 'urdf_sha256'")
    names = header.get("joint_names")
    if not (
        isinstance(names, list)
        and names
        and all(isinstance(n, str) and n and n.isprintable() for n in names)
        and len(set(names)) == len(names)
    ):
        raise bad("joint_names", "a non-empty list of distinct joint names")
    period = header.get("control_period_s")
    if not (_is_number(period) and math.isfinite(period) and period > 0):
        raise bad("control_period_s", "a finite number > 0 (seconds)")
    for key in ("cell", "planning"):
        if key in header and not isinstance(header[key], dict):
            raise bad(key, "a mapping")
    for key in ("valve_open_delay_s", "valve_close_delay_s"):
        v = header.get("planning", {}).get(key, 0.0)
        if not (_is_number(v) and math.isfinite(v)):
            raise SprayStackError(
                f"{p}: trajectory header 'planning.{key}' must be a finite number, got {v!r}"
            )
    if "created_utc" in header and not isinstance(header["created_utc"], str):
        raise bad("created_utc", "a string")
    if "samples" in header and not (
        isinstance(header["samples"], int) and not isinstance(header["samples"], bool)
    ):
        raise bad("samples", "an integer")
    events = header.get("valve_events", [])
    if not isinstance(events, list):
        raise bad("valve_events", "a list of {time_s, open, stroke, paint_edge_time_s}")
    for i, e in enumerate(events):
        if not (
            isinstance(e, dict)
            and _is_number(e.get("time_s"))
            and math.isfinite(e["time_s"])
            and isinstance(e.get("open"), bool)
        ):
            got = _one_line(repr(e))
            got = got if len(got) <= 60 else got[:57] + "..."
            raise SprayStackError(
                f"{p}: trajectory header valve_events[{i}] must have a finite number "
                f"'time_s' and a true/false 'open', got {got}"
            )


def check_trajectory(
    traj: TrajectoryFile,
    velocity_limits: np.ndarray | None = None,
    where: str | Path = "",
    jump_factor: float | None = None,
) -> None:
    """The one consistency check of a timed trajectory, for a file being loaded and for the
    executor's pre-flight: shapes, samples exactly one period apart from t = 0, finite q and
    qd, valve shut at the first and last sample; with ``velocity_limits`` (rad/s, in
    ``traj.joint_names`` order) also |qd| within them (+1 %) and no set-point jump
    (|dq| <= ``jump_factor`` x v_max x period). SprayStackError naming ``where`` and the sample.
    """
    p = f"{where}: " if where else ""
    period = traj.control_period_s
    if not (_is_number(period) and math.isfinite(period) and period > 0):
        raise SprayStackError(f"{p}trajectory control_period_s must be a finite number > 0")
    arrays = {"time_s": traj.time_s, "q": traj.q, "qd": traj.qd, "valve_open": traj.valve_open}
    header = {"joint_names": list(traj.joint_names), "control_period_s": period}
    _check_arrays(p, header, {k: np.asarray(v) for k, v in arrays.items()})
    if velocity_limits is not None:
        factor = _JUMP_FACTOR if jump_factor is None else jump_factor
        _check_velocity(p, traj, np.asarray(velocity_limits, float), factor)


def _check_arrays(p, header: dict, arrays: dict[str, np.ndarray]) -> None:
    """Dtypes, shapes, time grid, finiteness and valve state of the samples."""
    names = header["joint_names"]
    n = len(names)
    for key, a in arrays.items():
        if a.dtype.kind not in _ARRAY_KINDS:
            raise SprayStackError(
                f"{p}trajectory array '{key}' must be numeric or bool, got dtype {a.dtype}"
            )
    N = arrays["time_s"].shape[0] if arrays["time_s"].ndim == 1 else None
    if N is None:
        raise SprayStackError(
            f"{p}trajectory array 'time_s' must be 1-D (samples,), got shape "
            f"{arrays['time_s'].shape}"
        )
    for key, want in (("q", (N, n)), ("qd", (N, n)), ("valve_open", (N,))):
        if arrays[key].shape != want:
            raise SprayStackError(
                f"{p}trajectory array '{key}' has shape {arrays[key].shape}, expected {want} "
                f"({N} samples of time_s, {n} joint_names)"
            )
    if N < 2:
        raise SprayStackError(f"{p}trajectory has {N} sample(s); at least 2 are needed")
    if "samples" in header and header["samples"] != N:
        raise SprayStackError(
            f"{p}trajectory header says {header['samples']} samples, arrays hold {N}"
        )
    period = float(header["control_period_s"])
    t = arrays["time_s"].astype(float)
    if not (math.isfinite(t[0]) and t[0] == 0.0):
        raise SprayStackError(f"{p}trajectory time_s must start at 0, starts at {float(t[0])!r} s")
    expected = np.arange(N) * period
    off = ~(np.abs(t - expected) <= 1e-9 + 1e-6 * period)  # also catches NaN
    if off.any():
        k = int(np.argmax(off))
        raise SprayStackError(
            f"{p}trajectory time_s[{k}] = {float(t[k])!r} s, but sample {k} must be at "
            f"{k} x control_period_s = {expected[k]:.9g} s (control_period_s "
            f"{period:.9g} s in the header does not match the samples)"
        )
    for key, unit in (("q", "rad"), ("qd", "rad/s")):
        bad = ~np.isfinite(arrays[key].astype(float))
        if bad.any():
            k, j = (int(x) for x in np.argwhere(bad)[0])
            raise SprayStackError(
                f"{p}trajectory {key} of joint '{names[j]}' is {arrays[key][k, j]} {unit} "
                f"at sample {k} (t = {t[k]:.4f} s); all q and qd must be finite"
            )
    valve = arrays["valve_open"]
    if not np.all((valve == 0) | (valve == 1)):
        k = int(np.argmax(~((valve == 0) | (valve == 1))))
        raise SprayStackError(
            f"{p}trajectory valve_open must be 0 or 1, is {valve[k]} at sample {k} "
            f"(t = {t[k]:.4f} s)"
        )
    for k, where in ((0, "first"), (N - 1, "last")):
        if valve[k]:
            raise SprayStackError(
                f"{p}trajectory valve is open at the {where} sample (t = {t[k]:.4f} s); "
                "a trajectory must start and end with the valve closed"
            )


def _check_limits(p, traj: TrajectoryFile, robot: Any) -> None:
    """|qd| within the robot's velocity limits (+1 %) and no set-point jumps between samples
    (|dq| <= 1.5 x v_max x period per joint)."""
    model_names = tuple(getattr(robot, "joint_names", ()) or ())
    vmax = np.asarray(robot.velocity_limits, float)
    if model_names and sorted(model_names) != sorted(traj.joint_names):
        raise SprayStackError(
            f"{p}trajectory joints {list(traj.joint_names)} do not match robot "
            f"'{traj.robot.name}' joints {list(model_names)}"
        )
    if model_names and vmax.shape == (len(model_names),):
        # a robot.yaml may list its joints in another order than the plant (and the file)
        by_name = dict(zip(model_names, vmax, strict=True))
        vmax = np.array([by_name[n] for n in traj.joint_names])
    if vmax.shape != (len(traj.joint_names),):
        raise SprayStackError(
            f"{p}robot '{traj.robot.name}' has {vmax.size} velocity limits for "
            f"{len(traj.joint_names)} trajectory joints"
        )
    _check_velocity(p, traj, vmax, _JUMP_FACTOR)


def _check_velocity(p, traj: TrajectoryFile, vmax: np.ndarray, jump_factor: float) -> None:
    t, names = traj.time_s, traj.joint_names
    over = np.abs(traj.qd) > vmax * _VELOCITY_MARGIN
    if over.any():
        k, j = (int(x) for x in np.argwhere(over)[0])
        raise SprayStackError(
            f"{p}trajectory qd of joint '{names[j]}' is {traj.qd[k, j]:.4f} rad/s at sample "
            f"{k} (t = {t[k]:.4f} s), over its velocity limit {vmax[j]:.4f} rad/s (+1 %)"
        )
    step = np.abs(np.diff(traj.q, axis=0))
    allowed = jump_factor * vmax * traj.control_period_s
    jump = step > allowed
    if jump.any():
        k, j = (int(x) for x in np.argwhere(jump)[0])
        raise SprayStackError(
            f"{p}trajectory q of joint '{names[j]}' jumps {step[k, j]:.4f} rad between "
            f"samples {k} and {k + 1} (t = {t[k]:.4f}-{t[k + 1]:.4f} s), more than "
            f"{jump_factor:g} x velocity limit x control period = {allowed[j]:.4f} rad "
            "(a set-point jump)"
        )
