"""Trajectory artefact: round trip, CSV, refusal of other robots / newer versions, atomicity."""

from __future__ import annotations

import json

import numpy as np
import pytest

import stack.trajectory as trajectory
from stack.errors import SprayStackError
from stack.robot import RobotId
from stack.trajectory import (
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

    from stack.timing import ValveEvent

    tr = _traj(20)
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
