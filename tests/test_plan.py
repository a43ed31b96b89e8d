"""`spraystack plan`: the whole chain on a demo cell, the artefact, and bad cell configs."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import run_in_process

from stack.errors import ConfigError, SprayStackError
from stack.jobs.plan import paint_flow
from stack.motion.robot import builtin_robot_yaml, load_robot_description
from stack.motion.trajectory import ValveDelays, ValveEvent, load_trajectory
from stack.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
PLATE_CELL = ROOT / "sim_configs" / "plate.yaml"


def run_cli(*args):
    return run_in_process("plan", *args, cwd=ROOT)


@pytest.fixture()
def plate_plan(planned_plate_json):
    """`spraystack plan plate.yaml --json`, planned once per session (conftest)."""
    return planned_plate_json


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
        (
            "planner: {ik: {angle_tol: 1}}\n",
            "planner.ik: unknown key 'angle_tol' — did you mean 'angle_tol_deg'?",
        ),
        ("cell: {nam: x}\n", "cell: unknown key 'nam' — did you mean 'name'?"),
        ("executor: {following_error_deg: -1}\n", "executor.following_error_deg"),
        (
            "planner: {timing: {allow_failed_poses: true}}\n",
            "planner.timing.allow_failed_poses: a plan paints every pose or refuses",
        ),
    ],
)
def test_bad_cell_configs(tmp_path, content, message):
    cfg = tmp_path / "cell.yaml"
    data = yaml.safe_load(PLATE_CELL.read_text())
    for section, values in yaml.safe_load(content).items():  # merged: no duplicate keys
        data[section] = {**data.get(section, {}), **values}
    cfg.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as exc:  # refused on the model, before any planning
        load_scenario(cfg)
    assert message in str(exc.value) and "\n" not in str(exc.value)
    res = run_cli(str(cfg), "--out", str(tmp_path / "o"))
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert message in lines[-1] and lines[-1].startswith("spraystack plan: error:"), res.stderr
    assert not (tmp_path / "o").exists()


def test_trajectory_too_close_to_the_part_is_refused(tmp_path, plate_plan):
    """The timed trajectory is checked between the IK poses; too little clearance: no plan."""
    _, report = plate_plan
    c = report["swept_clearance"]
    # queried only where the last clearance could have been used up (test_kinematics)
    assert 0 < c["checked_configurations"] < report["samples"]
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

    cfg = load_cell(PLATE_CELL)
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


ROS_ARM = ROOT / "tests" / "data" / "ros_arm"


def test_ros_style_urdf_plans_and_runs_unedited(tmp_path, capfd):
    """World link, transmissions, STL meshes, package:// URIs, gun from robot.yaml: plan and
    run take the ROS package as it is; Drake's parser warnings are one line and a log."""
    urdf = ROS_ARM / "ros_arm_description" / "urdf" / "ros_arm.urdf"
    before = urdf.read_bytes()
    cell = ROS_ARM / "plate_cell.yaml"
    capfd.readouterr()
    res = run_cli(str(cell), "--out", str(tmp_path / "plan"))
    assert res.returncode == 0, res.stderr
    notes = [x for x in res.stderr.splitlines() if "parser" in x]
    assert len(notes) == 1 and notes[0].startswith("spraystack plan: note: Drake's URDF parser"), (
        res.stderr
    )
    assert "safety_controller" not in res.stderr.replace(notes[0], "")
    assert "safety_controller" not in capfd.readouterr().err  # nor from Drake's C++ logger
    log = tmp_path / "plan" / "drake_parser.log"
    assert "safety_controller" in log.read_text()
    report = json.loads((tmp_path / "plan" / "report.json").read_text())
    assert report["ik_success_fraction"] == 1.0 and report["robot"]["name"] == "ros_arm"
    run = run_in_process(
        "run", str(cell), "--trajectory", str(tmp_path / "plan"), "--out", str(tmp_path / "run"),
        "--no-replay", "--json", cwd=ROOT,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    r = json.loads(run.stdout)
    assert r["completed"] is True and r["robot"]["name"] == "ros_arm"
    assert max(r["max_following_error_rad"].values()) < 0.01
    assert urdf.read_bytes() == before  # the user's file is never edited
    from stack.jobs.outdir import check_output_directory

    # every file plan and run wrote is one of theirs: the next plan / run may replace them
    check_output_directory(tmp_path / "plan", "plan")
    check_output_directory(tmp_path / "run", "run")


def test_a_plan_output_is_recognised_as_one(plate_plan):
    from stack.jobs.outdir import check_output_directory

    out, _ = plate_plan
    assert check_output_directory(out, "plan") == out.resolve()


def test_unreachable_cell_fails_early_saying_where_and_why(tmp_path):
    cfg = tmp_path / "cell.yaml"
    text = (ROS_ARM / "plate_cell.yaml").read_text()
    text = text.replace("description: robot.yaml", f"description: {ROS_ARM}/robot.yaml")
    cfg.write_text(text.replace("[0.1142, -0.5213, -0.1609]", "[-0.85, 0, -0.2]"))
    res = run_cli(str(cfg), "--out", str(tmp_path / "o"))
    assert res.returncode == 2, res.stderr
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith("spraystack plan: error: IK (first pass over 60 sampled poses):")
    assert "poses not reached at x" in last and "(cell frame; strokes [" in last, last
    assert "`spraystack place CELL.yaml` searches a base pose" in last, last
    assert "IK:" not in res.stderr  # the full IK never started
    assert not (tmp_path / "o").exists()


def _report(**timing):
    return {
        "thickness_um": {
            "within_tolerance_fraction": 0.5,
            "samples": 200,
            "mean": 70.0,
            "min": 40.0,
            "max": 120.0,
        },
        "thickness_um_ideal_path": {"within_tolerance_fraction": 1.0},
        "joint_limits_ok": False,
        "timing": timing,
        "strokes": 18,
        "speed_mm_s": 370.8,
    }


def test_warnings_name_the_fix_and_which_speed_is_which():
    from stack.cli.plan import load_cell, plan_warnings

    cfg = load_cell(PLATE_CELL)
    slowed = [
        {"target_speed_m_s": 0.3708, "reachable_speed_m_s": 0.30, "limiting": "x"},
        {"target_speed_m_s": 0.927, "reachable_speed_m_s": 0.60, "limiting": "x"},
    ]
    film, limits = plan_warnings(_report(speed_issues=slowed), cfg, 90.0)
    assert "slower than their target speeds (371 mm/s raster speed, up to 927 mm/s where " in film
    assert "planner.ik.joint_limit_margin_rad (now 0.02)" in limits
    assert "robot.base_pose; `spraystack place` searches one" in limits
    film, _ = plan_warnings(_report(speed_issues=slowed[:1]), cfg, 90.0)
    assert "slower than the 371 mm/s this film needs" in film


def test_empty_config_is_refused(tmp_path):
    cfg = tmp_path / "cell.yaml"
    cfg.write_text("# nothing yet\n")
    res = run_cli(str(cfg), "--out", str(tmp_path / "o"))
    assert res.returncode == 2
    assert "the config file is empty" in res.stderr.strip().splitlines()[-1]


def test_paths_previews_a_cell_config(tmp_path):
    res = run_in_process(
        "paths", "--config", str(PLATE_CELL), "--out", str(tmp_path / "p"), "--json", cwd=ROOT
    )
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["part"] == "demo:plate"
    bad = tmp_path / "cell.yaml"
    bad.write_text(PLATE_CELL.read_text().replace("cell: {name:", "cell: {nam:"))
    res = run_in_process("paths", "--config", str(bad), "--out", str(tmp_path / "q"), cwd=ROOT)
    # checked as the cell it is
    assert res.returncode == 2 and "cell: unknown key 'nam'" in res.stderr


def test_a_part_in_the_wrong_units_says_so_first(tmp_path):
    part = ROOT / "tests" / "data" / "block_pocket_mm.stl"
    res = run_in_process("paths", str(part), "--units", "m", "--out", str(tmp_path / "p"))
    assert res.returncode == 2
    last = res.stderr.strip().splitlines()[-1]
    assert "200 x 120 x 40 m" in last and "check the units" in last, last
    res = run_in_process(  # refinement off: the size is checked before "too coarse"
        "paths", str(part), "--units", "m", "--no-subdivide", "--out", str(tmp_path / "p")
    )
    assert res.returncode == 2
    last = res.stderr.strip().splitlines()[-1]
    assert "m across read in m — wrong units?" in last and "--units mm" in last, last
    assert "subdivide" not in last


def test_ctrl_c_while_planning_says_so_in_one_line(tmp_path):
    """A real SIGINT to a real process (the point is the signal and the exit code), sent
    once IK has begun: on the hood, the longest demo plan, IK and what follows it take
    ~4 s, so a loaded host's late poll still lands inside the plan."""
    import signal
    import time

    err = tmp_path / "stderr"
    with open(err, "w") as fh:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "stack.cli",
                "plan",
                str(ROOT / "sim_configs" / "hood.yaml"),
                "--out",
                str(tmp_path / "o"),
            ],
            stdout=subprocess.DEVNULL,
            stderr=fh,
            cwd=ROOT,
        )
        deadline = time.monotonic() + 120
        while "IK:" not in err.read_text() and time.monotonic() < deadline:
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 130
    lines = [x for x in err.read_text().replace("\r", "\n").splitlines() if x.strip()]
    assert lines[-1] == "spraystack plan: interrupted", lines[-3:]
    assert not (tmp_path / "o").exists()


def test_run_repeats_the_plans_warnings(tmp_path):
    from stack.cli.plan import load_cell
    from stack.cli.run import run_warnings

    cfg = load_cell(PLATE_CELL)
    (tmp_path / "plan").mkdir()
    (tmp_path / "plan" / "report.json").write_text(json.dumps(_report()))
    film = {"within_tolerance_fraction": 0.0, "samples": 200, "mean": 5.0, "min": 0.0, "max": 9.0}
    lines = run_warnings({"thickness_um": {"simulated": film}}, cfg, tmp_path, None)
    assert lines[0].startswith("plan: film: only 50.0 % of 200 points"), lines
    assert lines[1].startswith("plan: the timed trajectory violates joint limits"), lines
    assert lines[2].startswith("film (simulated): only 0.0 % of 200 points within 50 ± 10"), lines
    assert run_warnings({"thickness_um": {}}, cfg, tmp_path / "none", None) == []
