"""`spraystack plan`: the whole chain on a demo cell, the artefact, and bad cell configs."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from stack.errors import SprayStackError
from stack.jobs.plan import paint_flow
from stack.motion.robot import builtin_robot_yaml, load_robot_description
from stack.motion.trajectory import ValveDelays, ValveEvent, load_trajectory

ROOT = Path(__file__).resolve().parents[1]
PLATE_CELL = ROOT / "sim_configs" / "plate.yaml"


def run_cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "stack.cli", "plan", *args], capture_output=True, text=True, cwd=ROOT
    )


@pytest.fixture(scope="module")
def plate_plan(tmp_path_factory):
    out = tmp_path_factory.mktemp("plan") / "plate"
    res = run_cli(str(PLATE_CELL), "--out", str(out), "--json")
    assert res.returncode == 0, res.stderr
    return out, json.loads(res.stdout)


def test_plan_report_contract(plate_plan):
    out, report = plate_plan
    for key in (
        "poses",
        "ik_success_fraction",
        "cycle_time_s",
        "spray_time_s",
        "path_length_m",
        "tool_speed_within_2pct_fraction",
        "joint_limits_ok",
        "thickness_um",
        "seconds",
    ):
        assert key in report, key
    assert report["ik_success_fraction"] == 1.0
    assert report["joint_limits_ok"] is True
    assert report["ttoi"]["stopped_by"] in ("iterations", "stall", "complete")  # reproducible
    assert report["tool_speed_within_2pct_fraction"] >= 0.99
    assert set(report["path_length_m"]) == {"spray", "transition"}
    assert 0 < report["spray_time_s"] < report["cycle_time_s"]
    t = report["thickness_um"]
    assert t["samples"] == 200 and t["within_tolerance_fraction"] >= 0.98
    ideal = report["thickness_um_ideal_path"]
    # the timed path paints what the ideal one does, to within a micrometre on average
    assert abs(t["mean"] - ideal["mean"]) < 1.0
    assert json.loads((out / "report.json").read_text())["poses"] == report["poses"]
    for name in ("thickness_map.png", "joints.png", "tcp_speed.png", "ttoi_convergence.png"):
        assert (out / name).stat().st_size > 5000, name


def test_trajectory_artefact(plate_plan):
    out, report = plate_plan
    paint6 = load_robot_description(builtin_robot_yaml("paint6"))
    traj = load_trajectory(out, robot=paint6.robot_id)
    assert traj.control_period_s == pytest.approx(0.004)
    assert np.allclose(np.diff(traj.time_s), 0.004)
    assert traj.duration_s == pytest.approx(report["cycle_time_s"], abs=0.01)
    assert traj.cell["name"] == "demo-plate-cell"
    lines = (out / "trajectory.csv").read_text().splitlines()
    assert lines[0] == "time_s," + ",".join(traj.joint_names) + ",valve_open"
    assert len(lines) == len(traj.time_s) + 1
    # valve never open on air moves: every open run lies inside one stroke's events
    opens = [e for e in traj.valve_events if e["open"]]
    assert len(opens) == report["strokes"]
    orbit6 = load_robot_description(builtin_robot_yaml("orbit6"))
    with pytest.raises(SprayStackError, match="planned for robot 'paint6', not 'orbit6'"):
        load_trajectory(out, robot=orbit6.robot_id)


def test_paint_flow_follows_valve_delays():
    t = np.arange(0.0, 2.0, 0.004)
    events = [ValveEvent(0.5, True, 0, 0.56), ValveEvent(1.2, False, 0, 1.24)]
    flow = paint_flow(t, events, ValveDelays(open_s=0.06, close_s=0.04))
    assert not flow[t < 0.56].any()
    assert flow[(t >= 0.5601) & (t < 1.2399)].all()
    assert not flow[t >= 1.2401].any()


@pytest.mark.parametrize(
    "content, message",
    [
        ("robot: {description: nobot}\n", "no built-in robot 'nobot'"),
        ("planner: {ik: {angle_tol: 1}}\n", "planner.ik: unknown keys ['angle_tol']"),
        ("cell: {nam: x}\n", "cell.nam"),
        ("executor: {following_error_deg: -1}\n", "executor.following_error_deg"),
    ],
)
def test_bad_cell_configs(tmp_path, content, message):
    cfg = tmp_path / "cell.yaml"
    data = yaml.safe_load(PLATE_CELL.read_text())
    for section, values in yaml.safe_load(content).items():  # merged: no duplicate keys
        data[section] = {**data.get(section, {}), **values}
    cfg.write_text(yaml.safe_dump(data))
    res = run_cli(str(cfg), "--out", str(tmp_path / "o"))
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert message in lines[-1] and lines[-1].startswith("spraystack plan: error:"), res.stderr
    assert not (tmp_path / "o").exists()


def test_trajectory_too_close_to_the_part_is_refused(tmp_path, plate_plan):
    """The timed trajectory is checked between the IK poses; too little clearance: no plan."""
    _, report = plate_plan
    c = report["swept_clearance"]
    assert c["checked_configurations"] > report["samples"]
    cfg = tmp_path / "cell.yaml"
    text = PLATE_CELL.read_text()
    assert "\nplanner:\n" in text
    cfg.write_text(text.replace("\nplanner:\n", "\nplanner:\n  swept_clearance_mm: 150\n"))
    res = run_cli(str(cfg), "--out", str(tmp_path / "o"))
    assert res.returncode == 2, res.stderr
    line = res.stderr.strip().splitlines()[-1]
    assert "the timed trajectory brings" in line and "of workpiece at t =" in line, line
    assert "planner.swept_clearance_mm is 150" in line
    assert not (tmp_path / "o").exists()


def test_patch_granularity_with_the_paper_aco(tmp_path):
    """The paper's model: one edge per patch, its ant colony; on the five-patch compound."""
    cfg = tmp_path / "cell.yaml"
    text = (ROOT / "sim_configs" / "compound.yaml").read_text()
    cfg.write_text(
        text.replace("granularity: stroke", "granularity: patch").replace(
            "method: aco", "method: paper-aco"
        )
    )
    res = run_cli(str(cfg), "--out", str(tmp_path / "o"), "--json")
    assert res.returncode == 0, res.stderr
    r = json.loads(res.stdout)
    assert r["patches"] == 5 and r["ttoi"]["method"] == "paper-aco"
    assert r["ik_success_fraction"] == 1.0 and r["joint_limits_ok"]
    opens = [e for e in load_trajectory(tmp_path / "o").valve_events if e["open"]]
    assert len(opens) == r["strokes"]


def test_tour_cut_short_by_the_time_cap_is_flagged():
    from stack.cli.plan import load_cell, plan_warnings

    cfg, _ = load_cell(PLATE_CELL)
    report = {
        "thickness_um": {"within_tolerance_fraction": 1.0},
        "thickness_um_ideal_path": {"within_tolerance_fraction": 1.0},
        "joint_limits_ok": True,
        "timing": {},
        "ttoi": {"stopped_by": "time_limit"},
    }
    (w,) = plan_warnings(report, cfg, 90.0)
    assert w.startswith("ttoi: the search was cut short by planner.ttoi.time_limit_s")
    report["ttoi"]["stopped_by"] = "iterations"
    assert plan_warnings(report, cfg, 90.0) == []
