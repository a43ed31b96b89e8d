"""`spraystack place`: base-pose search, the ready cell it writes, and what it says when no
base pose reaches the part; the diagnosis a failing plan shares with it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from stack.errors import ConfigError
from stack.jobs.place import (
    BasePose,
    candidate_poses,
    diagnose_unreached,
    mount_allowed,
    sample_targets,
)
from stack.motion.options import PlaceOptions
from stack.scenario import parse_scenario

ROOT = Path(__file__).resolve().parents[1]
ROS_CELL = ROOT / "tests" / "data" / "ros_arm" / "plate_cell.yaml"


def cli(*args, cwd=ROOT):
    return subprocess.run(
        [sys.executable, "-m", "stack.cli", *args], capture_output=True, text=True, cwd=cwd
    )


def moved_cell(tmp_path: Path, xyz, extra: str = "") -> Path:
    """The ROS arm plate cell with the robot somewhere else (and ``extra`` robot keys)."""
    text = ROS_CELL.read_text().replace(
        "base_pose: {xyz: [0.1142, -0.5213, -0.1609], rpy_deg: [0, 0, 70.185]}",
        f"base_pose: {{xyz: {list(xyz)}, rpy_deg: [0, 0, 0]}}{extra}",
    )
    text = text.replace("description: robot.yaml", f"description: {ROS_CELL.parent}/robot.yaml")
    cfg = tmp_path / "cell.yaml"
    cfg.write_text(text)
    return cfg


def test_place_finds_a_pose_and_writes_a_cell_that_plans(tmp_path):
    cfg = moved_cell(tmp_path, [-0.85, 0, -0.2])  # 74 % of the poses from here
    out = tmp_path / "place"
    res = cli("place", str(cfg), "--out", str(out), "--json")
    assert res.returncode == 0, res.stderr
    r = json.loads(res.stdout)
    assert r["found"] and r["best"]["full_check_fraction"] >= 0.99, r["message"]
    assert r["checked_by"] == "full check" and r["reach_m"] > 1.0
    assert sorted(p.name for p in out.iterdir()) == ["cell.yaml", "place.json", "reachability.png"]
    assert (out / "reachability.png").stat().st_size > 10_000
    placed = yaml.safe_load((out / "cell.yaml").read_text())
    assert placed["robot"]["base_pose"] == r["best"]["base_pose"]
    assert Path(placed["robot"]["description"]).is_absolute()  # the new file lives elsewhere
    assert (out / "cell.yaml").read_text().startswith("# written by `spraystack place")
    plan = cli("plan", str(out / "cell.yaml"), "--out", str(tmp_path / "plan"), "--json")
    assert plan.returncode == 0, plan.stderr
    assert json.loads(plan.stdout)["ik_success_fraction"] == 1.0


def test_place_says_so_when_no_pose_exists(tmp_path):
    """A floor-mounted arm beside the hood: nowhere reaches it (the reach shortfall named)."""
    cfg = moved_cell(
        tmp_path,
        [-1.0, 0, -0.3],
        "\n  place: {mounts: [floor], candidates: 60, refine: 2, dense_poses: 120}",
    )
    cfg.write_text(cfg.read_text().replace("mesh: demo:plate", "mesh: demo:hood"))
    res = cli("place", str(cfg), "--out", str(tmp_path / "place"))
    assert res.returncode == 1, res.stderr
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith("spraystack place: no base pose reaches 99 % of the part"), last
    assert "(mounts tried: floor)" in last and "poses not reached at x" in last, last
    assert "beyond the arm's reach" in last, last
    assert (tmp_path / "place" / "reachability.png").is_file()  # the best try, drawn


def test_diagnosis_names_a_part_too_large_for_the_arm():
    rng = np.random.default_rng(0)
    pts = rng.uniform([-2, -1, 0], [2, 1, 0.2], size=(400, 3))
    unreached = np.linalg.norm(pts, axis=1) > 1.2
    text = diagnose_unreached(
        pts, np.zeros(400, int), {0: 3}, unreached, np.zeros(3), 1.5, [("joint2",)] * 5
    )
    assert f"{unreached.sum()} of 400 poses not reached" in text
    assert "patches [3]" in text and "joint2 is at its limit at 5 of them" in text
    assert "beyond the arm's reach (1.50 m from the base" in text
    assert "the part is larger than the robot can reach from any base" in text
    assert "arm reaches 3.00 m across (short by" in text


def test_mounts_stand_where_they_can():
    lo, hi = np.array([-0.5, -0.3, 0.0]), np.array([0.5, 0.3, 0.2])
    assert not mount_allowed("floor", (0, 0, -0.5), lo, hi, 0.2)  # under the part
    assert mount_allowed("floor", (-0.8, 0, -0.5), lo, hi, 0.2)
    assert not mount_allowed("wall", (0, 0, 1.0), lo, hi, 0.2)  # a wall is beside the part
    assert mount_allowed("ceiling", (0, 0, 1.0), lo, hi, 0.2)
    assert not mount_allowed("ceiling", (-0.8, 0, 0.3), lo, hi, 0.2)  # below the top
    assert BasePose("ceiling", (0, 0, 1), 30).rpy_deg == (180.0, 0.0, 30)
    place = PlaceOptions(mounts=["floor", "ceiling"], candidates=40, z_m=(-1.0, 1.5))
    bounds = {"x_m": (-1.5, 1.5), "y_m": (-1.5, 1.5), "z_m": place.z_m}
    poses = candidate_poses(place, bounds, lo, hi, np.random.default_rng(0))
    assert {p.mount for p in poses} == {"floor", "ceiling"}
    for p in poses:
        assert mount_allowed(p.mount, p.xyz, lo, hi, place.part_clearance_m)
        assert -1.0 <= p.xyz[2] <= 1.5 and -180 <= p.yaw_deg <= 180


def test_place_config_is_checked():
    with pytest.raises(ConfigError, match=r"robot.place.x_m: lower bound must be < upper"):
        parse_scenario({"robot": {"place": {"x_m": [1, 0]}}}, "c.yaml")
    with pytest.raises(ConfigError, match=r"robot.place.mounts.0"):
        parse_scenario({"robot": {"place": {"mounts": ["roof"]}}}, "c.yaml")


def test_samples_cover_every_stroke_end():
    from stack.surface.raster import Stroke

    strokes = [
        Stroke(0, k, np.c_[np.arange(11.0), np.full(11, k), np.zeros(11)], *[None] * 4)
        for k in range(3)
    ]
    idx = sample_targets(strokes, 20, per_stroke=2)
    assert {0, 10, 11, 21, 22, 32} <= set(idx.tolist()) and len(idx) == 20
    assert len(set(idx.tolist())) == 20
