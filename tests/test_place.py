"""`spraystack place`: the base-pose search, the ready cell it writes — which `plan` accepts
for every robot shipped and every test robot — what it says when no base pose reaches the
part, and the diagnosis a failing plan shares with it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import run_in_process
from robots_in_code import iiwa7_like, panel_cell, xarm6_like

from stack.errors import ConfigError
from stack.motion.options import PlaceOptions
from stack.motion.place import (
    BasePose,
    candidate_poses,
    diagnose_unreached,
    longest_reach,
    mount_allowed,
    robot_reach,
    sample_targets,
)
from stack.scenario import parse_scenario

ROOT = Path(__file__).resolve().parents[1]
ROS_CELL = ROOT / "tests" / "data" / "ros_arm" / "plate_cell.yaml"
#: a quick search: enough for a small panel, the tests are about what place promises
QUICK = (
    "{candidates: 32, refine: 2, refine_rounds: 1, sample_poses: 16, dense_poses: 80, "
    "full_checks: 2"
)


def cli(*args, cwd=ROOT):
    return run_in_process(*args, cwd=cwd)


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SPRAYSTACK_CACHE", str(tmp_path / "cache"))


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


ROBOTS = {  # robot.yaml, panel (m), where the cell first puts it, search bounds
    "paint6": (lambda d: "paint6", (0.8, 0.5), "[-1.3, 0, -0.4]", ""),
    "orbit6": (lambda d: "orbit6", (0.6, 0.4), "[-0.9, 0, -0.3]", ""),
    "xarm6": (xarm6_like, (0.4, 0.3), "[-0.9, 0, 0]", ""),
    "iiwa7": (iiwa7_like, (0.4, 0.3), "[-1.0, 0, 0]", ", z_m: [-0.4, -0.2]"),
}


@pytest.mark.parametrize("robot", list(ROBOTS))
def test_place_found_means_plan_accepts_the_written_cell(tmp_path, cache, robot):
    """Each robot starts out of reach of a panel; place finds a pose by running the plan
    itself, and `spraystack plan` of the cell it writes agrees to the second."""
    make, size, xyz, bounds = ROBOTS[robot]
    description = make(tmp_path)
    base = f"{{xyz: {xyz}, rpy_deg: [0, 0, 0]}}\n  place: {QUICK}{bounds}}}"
    cfg = panel_cell(tmp_path / "cell", description, base, size)
    out = tmp_path / "place"
    res = cli("place", str(cfg), "--out", str(out), "--json")
    assert res.returncode == 0, res.stderr
    r = json.loads(res.stdout)
    assert r["found"] and r["checked_by"] == "full check", r["message"]
    best = r["best"]
    assert best["plan_accepted"] and best["full_check_fraction"] == 1.0
    assert best["cycle_time_s"] > 0 and not best["cell_base_pose"]
    assert "`spraystack plan` accepts it" in r["message"]
    own = [c for c in r["candidates"] if c["cell_base_pose"]]
    assert len(own) == 1 and own[0]["base_pose"]["xyz"] == json.loads(xyz)
    assert 0.3 < r["reach_m"] < r["longest_reach_m"]
    assert sorted(p.name for p in out.iterdir()) == ["cell.yaml", "place.json", "reachability.png"]
    placed = yaml.safe_load((out / "cell.yaml").read_text())
    assert placed["robot"]["base_pose"] == best["base_pose"]
    assert (out / "cell.yaml").read_text().startswith("# written by `spraystack place")
    plan = cli("plan", str(out / "cell.yaml"), "--out", str(tmp_path / "plan"), "--json")
    assert plan.returncode == 0, plan.stderr
    report = json.loads(plan.stdout)
    assert report["ik_success_fraction"] == 1.0
    assert report["cycle_time_s"] == pytest.approx(best["cycle_time_s"], abs=1e-6)


def test_the_cells_own_base_pose_is_always_a_candidate(tmp_path, cache):
    """Nothing in the search bounds reaches the panel, but the cell's own base pose plans:
    place says so instead of refusing the cell the user has."""
    own = "{xyz: [0, -0.45, 0], rpy_deg: [0, 0, 90]}"
    base = f"{own}\n  place: {QUICK}, x_m: [2, 3], y_m: [2, 3]}}"
    cfg = panel_cell(tmp_path / "cell", xarm6_like(tmp_path), base)
    res = cli("place", str(cfg), "--out", str(tmp_path / "place"), "--json")
    assert res.returncode == 0, res.stderr
    r = json.loads(res.stdout)
    assert r["found"] and r["best"]["cell_base_pose"] and r["best"]["plan_accepted"]
    assert r["best"]["base_pose"] == {"xyz": [0.0, -0.45, 0.0], "rpy_deg": [0.0, 0.0, 90.0]}
    assert r["message"].startswith("the cell's own base pose (floor at [0.0, -0.45")
    # the xArm6's transmission typo is mended in the copy, said once, and stops nothing
    notes = [ln for ln in res.stderr.splitlines() if "note:" in ln]
    assert notes == [
        "spraystack place: note: xarm6.urdf: transmission 'tran4' names actuator 'motor3', as "
        "'tran3' does: renamed 'joint4_motor'"
    ]


def test_place_says_so_when_no_pose_exists(tmp_path):
    """A floor-mounted arm beside the hood: nowhere reaches it (the reach shortfall named),
    nor does the cell's own base pose, which the plan refuses in its own words."""
    cfg = moved_cell(
        tmp_path,
        [-1.0, 0, -0.3],
        "\n  place: {mounts: [floor], candidates: 40, refine: 2, refine_rounds: 2, "
        "dense_poses: 80}",
    )
    cfg.write_text(cfg.read_text().replace("mesh: demo:plate", "mesh: demo:hood"))
    res = cli("place", str(cfg), "--out", str(tmp_path / "place"), "--json")
    assert res.returncode == 8, res.stderr  # Exit.NOT_FOUND (1 is a safe stop after a fault)
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith(
        "spraystack place: no base pose that `spraystack plan` accepts (mounts tried: floor, "
        "and the cell's own)"
    ), last
    assert "poses not reached at x" in last and "beyond the arm's reach" in last, last
    r = json.loads(res.stdout)
    own = [c for c in r["candidates"] if c["cell_base_pose"]][0]
    assert own["planned"] and not own["plan_accepted"]
    assert own["plan_refusal"].startswith("IK (first pass over ")
    assert (tmp_path / "place" / "reachability.png").is_file()  # the best try, drawn


def test_reach_is_the_workspace_the_part_can_use(cache, tmp_path):
    """The xArm6 is sold with 0.7 m of reach: pointing the gun down it has about that; the
    arm stretched straight up reaches much farther, and is no use to a part."""
    from stack.motion.robot import build_robot_model

    model = build_robot_model(xarm6_like(tmp_path))
    down = robot_reach(model)
    assert 0.6 < down < 0.85
    assert longest_reach(model) > 1.1
    sideways = robot_reach(model, [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    assert abs(sideways - down) < 0.3


def test_the_written_cell_takes_numpy_floats(tmp_path):
    """A refined pose holds numpy floats: cell.yaml and place.json still get plain numbers."""
    from stack.jobs.place import placed_config

    cfg = tmp_path / "cell.yaml"
    cfg.write_text(ROS_CELL.read_text())
    pose = BasePose("floor", tuple(np.array([0.1, -0.52, -0.16])), np.float64(70.2))
    text = placed_config(cfg, pose, "test")
    placed = yaml.safe_load(text)["robot"]["base_pose"]
    assert placed == {"xyz": [0.1, -0.52, -0.16], "rpy_deg": [0.0, 0.0, 70.2]}
    assert json.dumps(pose.as_dict())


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
    given = BasePose.of({"xyz": [1, 2, 3], "rpy_deg": [10, 5, 30]})
    assert given.mount == "cell" and given.given and given.rpy_deg == (10.0, 5.0, 30.0)
    assert BasePose.of({"xyz": [1, 2, 3], "rpy_deg": [180, 0, 30]}).mount == "ceiling"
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
