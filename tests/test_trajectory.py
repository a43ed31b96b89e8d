"""Trajectory artefact: round trip, CSV, refusal of other robots / newer versions, atomicity."""

from __future__ import annotations

import json

import numpy as np
import pytest

import stack.motion.trajectory as trajectory
from stack.errors import SprayStackError
from stack.motion.robot import RobotId
from stack.motion.trajectory import (
    FORMAT_VERSION,
    TrajectoryFile,
    load_trajectory,
    write_trajectory,
)

ROBOT = RobotId("paint6", "a" * 64)
NAMES = tuple(f"joint_{i}" for i in range(1, 7))


def _traj(k: int = 50) -> TrajectoryFile:
    t = np.arange(k) * 0.004
    q = np.column_stack([np.sin(t + i) for i in range(6)])
    qd = np.column_stack([np.cos(t + i) for i in range(6)])
    valve = (t > 0.05) & (t < 0.15)
    return TrajectoryFile(
        robot=ROBOT,
        joint_names=NAMES,
        control_period_s=0.004,
        time_s=t,
        q=q,
        qd=qd,
        valve_open=valve,
        valve_events=[{"time_s": 0.052, "open": True, "stroke": 0, "paint_edge_time_s": 0.11}],
        cell={"name": "demo_hood", "config_sha256": "c" * 64},
        planning={"ik": {"angle_tol_deg": 2.0}, "speed_m_s": 0.2563},
    )


def test_round_trip_and_csv(tmp_path):
    tr = _traj()
    npz, csv = write_trajectory(tmp_path, tr)
    assert npz.name == "trajectory.npz" and csv.name == "trajectory.csv"
    back = load_trajectory(tmp_path, robot=ROBOT, cell={"name": "demo_hood"})
    assert back.joint_names == NAMES and back.robot == ROBOT
    assert np.array_equal(back.q, tr.q) and np.array_equal(back.qd, tr.qd)
    assert np.array_equal(back.valve_open, tr.valve_open)
    assert back.valve_events == tr.valve_events and back.planning["speed_m_s"] == 0.2563
    assert back.format_version == FORMAT_VERSION and back.created_utc.endswith("Z")
    lines = csv.read_text().splitlines()
    assert lines[0] == "time_s," + ",".join(NAMES) + ",valve_open"
    assert len(lines) == 51
    row = lines[21].split(",")  # sample 20 (line 0 is the header)
    assert float(row[0]) == pytest.approx(20 * 0.004)
    assert float(row[3]) == pytest.approx(tr.q[20, 2], abs=1e-9)
    assert row[-1] in ("0", "1") and int(row[-1]) == int(tr.valve_open[20])
    with np.load(npz, allow_pickle=False) as z:  # readable without pickle
        header = json.loads(str(z["header"]))
    assert header["format"] == "spray-stack-trajectory" and header["samples"] == 50


def test_refuses_other_robot(tmp_path):
    write_trajectory(tmp_path, _traj())
    with pytest.raises(SprayStackError, match="planned for robot 'paint6', not 'orbit6'") as e:
        load_trajectory(tmp_path, robot=RobotId("orbit6", "a" * 64))
    assert "\n" not in str(e.value)
    with pytest.raises(SprayStackError, match="different 'paint6' model"):
        load_trajectory(tmp_path, robot=RobotId("paint6", "b" * 64))
    with pytest.raises(SprayStackError, match="cell name"):
        load_trajectory(tmp_path, cell={"name": "other_cell"})


def test_refuses_newer_version(tmp_path):
    tr = _traj()
    tr.format_version = FORMAT_VERSION + 1
    write_trajectory(tmp_path, tr)
    with pytest.raises(SprayStackError, match="newer than this spray-stack supports") as e:
        load_trajectory(tmp_path)
    assert "\n" not in str(e.value)


def test_refuses_foreign_files(tmp_path):
    (tmp_path / "trajectory.npz").write_bytes(b"not a zip")
    with pytest.raises(SprayStackError, match="not a spray-stack trajectory"):
        load_trajectory(tmp_path)
    with pytest.raises(SprayStackError, match="not found"):
        load_trajectory(tmp_path / "missing")


def test_atomic_write_leaves_no_partial_file(tmp_path, monkeypatch):
    write_trajectory(tmp_path, _traj(10))
    before = (tmp_path / "trajectory.npz").read_bytes()

    def boom(fh, **arrays):
        fh.write(b"PK partial")
        raise OSError("disk full")

    monkeypatch.setattr(trajectory.np, "savez_compressed", boom)
    with pytest.raises(OSError, match="disk full"):
        write_trajectory(tmp_path, _traj(50))
    assert (tmp_path / "trajectory.npz").read_bytes() == before  # old file intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["trajectory.csv", "trajectory.npz"]
    assert len(load_trajectory(tmp_path).time_s) == 10
    fresh = tmp_path / "fresh"
    with pytest.raises(OSError):
        write_trajectory(fresh, _traj(50))
    assert list(fresh.iterdir()) == []  # nothing half-written


def test_shape_mismatch_is_refused(tmp_path):
    tr = _traj()
    tr.qd = tr.qd[:-1]
    with pytest.raises(SprayStackError, match="disagree"):
        write_trajectory(tmp_path, tr)


def test_from_timed(tmp_path):
    from types import SimpleNamespace

    from stack.motion.timing import ValveEvent

    tr = _traj(50)  # valve closed again at the end
    timed = SimpleNamespace(
        joint_names=NAMES,
        control_period_s=0.004,
        time_s=tr.time_s,
        q=tr.q,
        qd=tr.qd,
        valve_open=tr.valve_open,
        valve_events=(ValveEvent(0.01, True, 0, 0.07),),
    )
    art = trajectory.from_timed(timed, ROBOT, cell={"name": "c"}, planning={"x": np.float64(1)})
    write_trajectory(tmp_path, art)
    back = load_trajectory(tmp_path, robot=ROBOT)
    assert back.valve_events[0]["paint_edge_time_s"] == 0.07 and back.planning["x"] == 1.0


# --- validation of loaded files: write a good file, tamper with it, check the refusal ---


def _npz(tmp_path):
    return tmp_path / "trajectory.npz"


def _tamper(tmp_path, header=None, drop=(), **arrays):
    """Rewrite the written trajectory.npz with ``header(h)`` applied to the header dict,
    ``arrays`` replaced and members in ``drop`` removed."""
    with np.load(_npz(tmp_path), allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    h = json.loads(str(data["header"]))
    if header is not None:
        header(h)
    data["header"] = np.array(json.dumps(h))
    data.update(arrays)
    for k in drop:
        data.pop(k)
    np.savez_compressed(_npz(tmp_path), **data)


def _refused(tmp_path, match, robot=None):
    with pytest.raises(SprayStackError, match=match) as e:
        load_trajectory(tmp_path, robot=robot)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(str(_npz(tmp_path)) + ": "), msg
    assert "Traceback" not in msg
    return msg


def _good(tmp_path, k=50):
    tr = _traj(k)
    write_trajectory(tmp_path, tr)
    load_trajectory(tmp_path, robot=ROBOT)  # the untampered file loads
    return tr


def _set(key, value):
    return lambda h: h.__setitem__(key, value)


def _del(key):
    return lambda h: h.pop(key)


def test_period_that_does_not_match_the_samples_is_refused(tmp_path):
    _good(tmp_path)  # samples every 4 ms
    _tamper(tmp_path, header=_set("control_period_s", 0.002))
    msg = _refused(tmp_path, r"time_s\[1\] = 0\.004 s, but sample 1 must be at")
    assert "0.002 s" in msg and "does not match the samples" in msg


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (_del("robot"), r"header has no 'robot'"),
        (
            _set("robot", "paint6"),
            r"'robot' must be a mapping with string 'name' and 'urdf_sha256'",
        ),
        (_set("robot", {"name": "paint6"}), r"'robot' must be a mapping"),
        (_set("robot", {"name": 6, "urdf_sha256": "a" * 64}), r"'robot' must be a mapping"),
        (_del("joint_names"), r"header has no 'joint_names'"),
        (_set("joint_names", "joint_1"), r"'joint_names' must be a non-empty list"),
        (_set("joint_names", []), r"'joint_names' must be a non-empty list"),
        (_set("joint_names", ["j"] * 6), r"list of distinct joint names"),
        (_set("joint_names", ["a\nb", *NAMES[1:]]), r"'joint_names' must be"),
        (_del("control_period_s"), r"header has no 'control_period_s'"),
        (_set("control_period_s", "4 ms"), r"'control_period_s' must be a finite number > 0"),
        (_set("control_period_s", 0), r"'control_period_s' must be a finite number > 0"),
        (_set("control_period_s", -0.004), r"'control_period_s' must be a finite number > 0"),
        (_set("control_period_s", float("nan")), r"'control_period_s' must be a finite number"),
        (_set("control_period_s", float("inf")), r"'control_period_s' must be a finite number"),
        (_set("control_period_s", True), r"'control_period_s' must be a finite number"),
        (_set("cell", ["demo_hood"]), r"'cell' must be a mapping"),
        (_set("planning", 3), r"'planning' must be a mapping"),
        (_set("planning", {"valve_open_delay_s": "50 ms"}), r"'planning.valve_open_delay_s'"),
        (_set("valve_events", {}), r"'valve_events' must be a list"),
        (_set("valve_events", [{"time_s": 0.1}]), r"valve_events\[0\] must have"),
        (_set("valve_events", [{"time_s": "x", "open": True}]), r"valve_events\[0\]"),
        (_set("samples", 49), r"header says 49 samples, arrays hold 50"),
        (_set("samples", "50"), r"'samples' must be an integer"),
        (_set("created_utc", 2024), r"'created_utc' must be a string"),
    ],
)
def test_bad_header_is_refused(tmp_path, edit, match):
    _good(tmp_path)
    _tamper(tmp_path, header=edit)
    _refused(tmp_path, match)


def test_wrong_number_of_joint_names_is_refused(tmp_path):
    _good(tmp_path)
    _tamper(tmp_path, header=_set("joint_names", list(NAMES[:5])))
    _refused(
        tmp_path, r"'q' has shape \(50, 6\), expected \(50, 5\) \(50 samples of time_s, 5 joint"
    )


def test_q_shorter_than_time_is_refused(tmp_path):
    tr = _good(tmp_path)
    _tamper(tmp_path, q=tr.q[:-1])
    _refused(tmp_path, r"'q' has shape \(49, 6\), expected \(50, 6\)")


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda tr: {"qd": tr.qd[:, :5]}, r"'qd' has shape \(50, 5\), expected \(50, 6\)"),
        (lambda tr: {"qd": tr.qd[:, :, None]}, r"'qd' has shape \(50, 6, 1\)"),
        (lambda tr: {"valve_open": np.zeros((50, 1), np.uint8)}, r"'valve_open' has shape"),
        (lambda tr: {"valve_open": np.zeros(51, np.uint8)}, r"'valve_open' has shape \(51,\)"),
        (lambda tr: {"time_s": tr.time_s[:, None]}, r"'time_s' must be 1-D"),
        (lambda tr: {"time_s": np.float64(0.0)}, r"'time_s' must be 1-D"),
        (lambda tr: {"q": tr.q.astype(str)}, r"'q' must be numeric or bool, got dtype <U"),
        (lambda tr: {"qd": tr.qd.astype(complex)}, r"'qd' must be numeric or bool"),
        (lambda tr: {"valve_open": np.array(["0"] * 50)}, r"'valve_open' must be numeric"),
        (
            lambda tr: {
                "time_s": tr.time_s[:1],
                "q": tr.q[:1],
                "qd": tr.qd[:1],
                "valve_open": np.zeros(1, np.uint8),
            },
            r"trajectory has 1 sample\(s\); at least 2 are needed",
        ),
        (
            lambda tr: {
                "time_s": tr.time_s[:0],
                "q": tr.q[:0],
                "qd": tr.qd[:0],
                "valve_open": np.zeros(0, np.uint8),
            },
            r"trajectory has 0 sample\(s\)",
        ),
    ],
)
def test_bad_arrays_are_refused(tmp_path, make, match):
    tr = _good(tmp_path)
    _tamper(tmp_path, **make(tr))
    _refused(tmp_path, match)


def _with(a, index, value):
    a = a.copy()
    a[index] = value
    return a


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda tr: {"time_s": tr.time_s + 0.004}, r"time_s must start at 0, starts at 0\.004 s"),
        (lambda tr: {"time_s": _with(tr.time_s, 0, np.nan)}, r"time_s must start at 0"),
        (lambda tr: {"time_s": _with(tr.time_s, 17, 17 * 0.004 + 1e-7)}, r"time_s\[17\] = "),
        (lambda tr: {"time_s": _with(tr.time_s, 5, np.nan)}, r"time_s\[5\] = nan s"),
        (lambda tr: {"time_s": _with(tr.time_s, 49, np.inf)}, r"time_s\[49\] = inf s"),
        (lambda tr: {"time_s": tr.time_s[::-1].copy()}, r"time_s must start at 0"),
        (
            lambda tr: {"q": _with(tr.q, (7, 2), np.nan)},
            r"q of joint 'joint_3' is nan rad at sample 7 \(t = 0\.0280 s\); all q and qd",
        ),
        (
            lambda tr: {"qd": _with(tr.qd, (40, 0), -np.inf)},
            r"qd of joint 'joint_1' is -inf rad/s at sample 40",
        ),
        (
            lambda tr: {"valve_open": _with(tr.valve_open.astype(np.uint8), 0, 1)},
            r"valve is open at the first sample \(t = 0\.0000 s\); a trajectory must start and",
        ),
        (
            lambda tr: {"valve_open": _with(tr.valve_open.astype(np.uint8), 49, 1)},
            r"valve is open at the last sample \(t = 0\.1960 s\)",
        ),
        (
            lambda tr: {"valve_open": np.ones(50, bool)},
            r"valve is open at the first sample",
        ),
        (
            lambda tr: {"valve_open": _with(tr.valve_open.astype(np.uint8), 20, 2)},
            r"valve_open must be 0 or 1, is 2 at sample 20",
        ),
    ],
)
def test_bad_samples_are_refused(tmp_path, make, match):
    tr = _good(tmp_path)
    _tamper(tmp_path, **make(tr))
    _refused(tmp_path, match)


def test_time_grid_tolerance_is_tight_but_not_bitwise(tmp_path):
    tr = _good(tmp_path)
    _tamper(tmp_path, time_s=tr.time_s + np.arange(50) * 1e-12)  # float noise: accepted
    assert len(load_trajectory(tmp_path).time_s) == 50
    _tamper(tmp_path, time_s=_with(tr.time_s, 30, 30 * 0.004 + 2e-8))  # 20 ns off: refused
    _refused(tmp_path, r"time_s\[30\]")


def test_integer_and_bool_arrays_load_as_float_and_bool(tmp_path):
    tr = _good(tmp_path)
    _tamper(
        tmp_path,
        q=np.zeros((50, 6), np.int32),
        qd=np.zeros((50, 6), bool),
        valve_open=tr.valve_open,
    )  # bool valve, written as uint8 normally
    back = load_trajectory(tmp_path)
    assert back.q.dtype == float and back.qd.dtype == float and back.valve_open.dtype == bool
    assert np.array_equal(back.valve_open, tr.valve_open)


def _refused_file(tmp_path, match):
    with pytest.raises(SprayStackError, match=match) as e:
        load_trajectory(tmp_path)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(str(_npz(tmp_path))), msg
    return msg


def test_truncated_file_is_refused(tmp_path):
    _good(tmp_path)
    data = _npz(tmp_path).read_bytes()
    for cut in (len(data) // 2, len(data) - 10, 30):
        _npz(tmp_path).write_bytes(data[:cut])
        _refused_file(tmp_path, r"not a spray-stack trajectory file or damaged")


def test_corrupted_member_is_refused(tmp_path):
    tr = _good(tmp_path)
    with np.load(_npz(tmp_path), allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    data["q"] = np.full_like(tr.q, 1.2345)
    np.savez(_npz(tmp_path), **data)  # stored, not compressed: the q bytes are findable
    raw = bytearray(_npz(tmp_path).read_bytes())
    at = raw.find(np.float64(1.2345).tobytes())
    assert at > 0
    raw[at : at + 8] = np.float64(9.0).tobytes()  # CRC no longer matches
    _npz(tmp_path).write_bytes(bytes(raw))
    msg = _refused_file(tmp_path, r"damaged \(BadZipFile: .*CRC")
    assert "q.npy" in msg


def test_compressed_member_garbled_is_refused(tmp_path):
    _good(tmp_path)
    raw = bytearray(_npz(tmp_path).read_bytes())
    mid = len(raw) // 2
    raw[mid : mid + 64] = bytes(64)  # zeroes in the middle of some deflate stream
    _npz(tmp_path).write_bytes(bytes(raw))
    _refused_file(tmp_path, r"not a spray-stack trajectory file or damaged")


@pytest.mark.parametrize("member", ["header", "time_s", "q", "qd", "valve_open"])
def test_missing_member_is_refused(tmp_path, member):
    _good(tmp_path)
    with np.load(_npz(tmp_path), allow_pickle=False) as z:
        data = {k: z[k] for k in z.files if k != member}
    np.savez_compressed(_npz(tmp_path), **data)
    msg = _refused_file(
        tmp_path, rf"not a complete spray-stack trajectory file \(missing {member};"
    )
    assert "has " in msg


@pytest.mark.parametrize(
    ("header", "match"),
    [
        (np.array("{not json"), r"trajectory header is not valid JSON"),
        (np.array("[1, 2]"), r"trajectory header must be a JSON object"),
        (np.array(3.0), r"header must be a JSON string, got a float64 array"),
        (np.array(["{}", "{}"]), r"header must be a JSON string, got a <U2 array of shape \(2,\)"),
        (np.array(b"{}"), r"header must be a JSON string"),
    ],
)
def test_bad_header_member_is_refused(tmp_path, header, match):
    _good(tmp_path)
    with np.load(_npz(tmp_path), allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    data["header"] = header
    np.savez_compressed(_npz(tmp_path), **data)
    _refused_file(tmp_path, match)


def test_npy_instead_of_npz_is_refused(tmp_path):
    with open(_npz(tmp_path), "wb") as fh:
        np.save(fh, np.arange(3.0))
    _refused_file(tmp_path, r"a single \.npy array, not \.npz")


def test_pickled_member_is_refused(tmp_path):
    _good(tmp_path)
    with np.load(_npz(tmp_path), allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    data["q"] = np.array([{"x": 1}] * 50, dtype=object)
    np.savez_compressed(_npz(tmp_path), **data)
    _refused_file(tmp_path, r"damaged \(ValueError: .*pickle")


# --- with a robot model: joint names, velocity limits and set-point jumps ---


@pytest.fixture(scope="module")
def paint6_desc():
    from stack.motion.robot import builtin_robot_yaml, load_robot_description

    return load_robot_description(builtin_robot_yaml("paint6"))


def _robot_traj(desc, k=100):
    dt = 0.004
    t = np.arange(k) * dt
    amp = 0.5 * desc.velocity_limits  # qd peaks at half the limit
    q = np.sin(t)[:, None] * amp
    qd = np.cos(t)[:, None] * amp
    return TrajectoryFile(
        robot=desc.robot_id,
        joint_names=desc.joint_names,
        control_period_s=dt,
        time_s=t,
        q=q,
        qd=qd,
        valve_open=(t > 0.1) & (t < 0.3),
    )


def test_planned_like_trajectory_passes_the_model_checks(tmp_path, paint6_desc):
    write_trajectory(tmp_path, _robot_traj(paint6_desc))
    back = load_trajectory(tmp_path, robot=paint6_desc)
    assert len(back.time_s) == 100


def test_velocity_over_the_limit_is_refused(tmp_path, paint6_desc):
    tr = _robot_traj(paint6_desc)
    v = paint6_desc.velocity_limits
    tr.qd[30, 1] = 1.005 * v[1]  # within the 1 % margin
    write_trajectory(tmp_path, tr)
    load_trajectory(tmp_path, robot=paint6_desc)
    tr.qd[30, 1] = 1.02 * v[1]
    tr.qd[60, 0] = -1.5 * v[0]  # later: the first offender is named
    write_trajectory(tmp_path, tr)
    msg = _refused(
        tmp_path,
        r"qd of joint 'joint_2' is 2\.6704 rad/s at sample 30 \(t = 0\.1200 s\), over its "
        r"velocity limit 2\.6180 rad/s",
        robot=paint6_desc,
    )
    assert "joint_1" not in msg
    load_trajectory(tmp_path, robot=paint6_desc.robot_id)  # only an id: no model checks
    load_trajectory(tmp_path)


def test_set_point_jump_is_refused(tmp_path, paint6_desc):
    tr = _robot_traj(paint6_desc)
    v, dt = paint6_desc.velocity_limits, 0.004
    tr.q[40:, 4] += 0.9 * v[4] * dt  # with the motion: step ~1.4 x v dt, still accepted
    write_trajectory(tmp_path, tr)
    load_trajectory(tmp_path, robot=paint6_desc)
    tr.q[70:, 4] += 1.6 * v[4] * dt
    write_trajectory(tmp_path, tr)
    msg = _refused(
        tmp_path,
        r"q of joint 'joint_5' jumps 0\.\d{4} rad between samples 69 and 70 "
        r"\(t = 0\.2760-0\.2800 s\), more than 1\.5 x velocity limit x control period = "
        r"0\.0377 rad \(a set-point jump\)",
        robot=paint6_desc,
    )
    assert "\n" not in msg
    load_trajectory(tmp_path, robot=paint6_desc.robot_id)  # only an id: no model checks


def test_model_with_other_joints_is_refused(tmp_path, paint6_desc):
    import dataclasses

    write_trajectory(tmp_path, _robot_traj(paint6_desc))
    names = paint6_desc.joint_names
    other = dataclasses.replace(paint6_desc, joint_names=("axis_1", *names[1:]))
    _refused(tmp_path, r"trajectory joints \['joint_1', .*\] do not match robot 'paint6'", other)
    # the same joints listed in another order (robot.yaml vs plant order) are matched by name
    reordered = dataclasses.replace(
        paint6_desc,
        joint_names=tuple(reversed(names)),
        velocity_limits=np.asarray(paint6_desc.velocity_limits)[::-1].copy(),
    )
    load_trajectory(tmp_path, robot=reordered)
    slow_first = np.asarray(paint6_desc.velocity_limits, float).copy()
    slow_first[0] = 1e-3  # joint_1's limit, found by name even in reversed order
    slowed = dataclasses.replace(
        paint6_desc, joint_names=tuple(reversed(names)), velocity_limits=slow_first[::-1].copy()
    )
    _refused(tmp_path, r"trajectory qd of joint 'joint_1'", slowed)


def test_model_like_object_is_checked(tmp_path, paint6_desc):
    from types import SimpleNamespace

    tr = _robot_traj(paint6_desc)
    tr.qd[10, 5] = 2 * paint6_desc.velocity_limits[5]
    write_trajectory(tmp_path, tr)
    model = SimpleNamespace(  # a RobotModel exposes the same three attributes
        robot_id=paint6_desc.robot_id,
        joint_names=paint6_desc.joint_names,
        velocity_limits=paint6_desc.velocity_limits,
    )
    _refused(tmp_path, r"qd of joint 'joint_6' .* at sample 10", model)


def test_encrypted_member_is_refused(tmp_path):
    _good(tmp_path)
    raw = bytearray(_npz(tmp_path).read_bytes())
    at = raw.find(b"PK\x01\x02")  # first central directory entry
    assert at > 0
    raw[at + 8] |= 0x01  # general purpose flag: encrypted
    _npz(tmp_path).write_bytes(bytes(raw))
    _refused_file(tmp_path, r"damaged \(RuntimeError: .*encrypted")


def test_member_claiming_a_huge_shape_is_refused(tmp_path):
    import zipfile

    _good(tmp_path)
    with np.load(_npz(tmp_path), allow_pickle=False) as z:
        data = {k: z[k] for k in z.files if k != "q"}
    np.savez(_npz(tmp_path), **data)
    hdr = "{'descr': '<f8', 'fortran_order': False, 'shape': (100000000000000, 6), }"
    hdr = hdr.ljust(118) + "\n"
    member = b"\x93NUMPY\x01\x00" + len(hdr).to_bytes(2, "little") + hdr.encode() + bytes(96)
    with zipfile.ZipFile(_npz(tmp_path), "a") as zf:
        zf.writestr("q.npy", member)
    _refused_file(tmp_path, r"damaged \((MemoryError|ValueError): ")


@pytest.mark.parametrize("compressed", [True, False])
def test_random_damage_never_gives_a_traceback(tmp_path, compressed):
    import random

    _good(tmp_path)
    if not compressed:
        with np.load(_npz(tmp_path), allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        np.savez(_npz(tmp_path), **data)
    good = _npz(tmp_path).read_bytes()
    rng = random.Random(7)
    refused = 0
    for _ in range(300):
        b = bytearray(good)
        if rng.random() < 0.5:
            for _ in range(rng.randint(1, 4)):
                b[rng.randrange(len(b))] = rng.randrange(256)
        else:
            b = b[: rng.randrange(len(b))]
        _npz(tmp_path).write_bytes(bytes(b))
        try:
            load_trajectory(tmp_path)
        except SprayStackError as e:  # anything else fails the test with its traceback
            assert "\n" not in str(e) and str(e).startswith(str(_npz(tmp_path)))
            refused += 1
    assert refused > 250
