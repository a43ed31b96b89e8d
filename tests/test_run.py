"""`spraystack run`: plan + execute on the Drake-simulated cell, faults, Ctrl-C, refusals."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import run_in_process

ROOT = Path(__file__).resolve().parents[1]
PLATE_CELL = ROOT / "sim_configs" / "plate.yaml"


def run_cli(*args, cwd=ROOT):
    return run_in_process("run", *args, cwd=cwd)


@pytest.fixture(scope="module")
def plate_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "plate"
    res = run_cli(str(PLATE_CELL), "--out", str(out), "--json")
    assert res.returncode == 0, res.stderr
    return out, json.loads(res.stdout)


def test_simulated_run_deposits_the_planned_coating(plate_run):
    out, r = plate_run
    assert r["completed"] and r["stop_reason"] is None
    assert r["cycle_time_s"] == pytest.approx(r["planned_cycle_time_s"], abs=0.005)
    # The simulated TCP follows the plan to a fraction of a milliradian; at ~2 m reach that
    # is under a millimetre at the gun, against a 60 mm spray radius: the deposited film must
    # match the prediction to well under a micrometre.
    assert max(r["max_following_error_rad"].values()) < 1e-3
    t = r["thickness_um"]
    assert abs(t["simulated"]["mean"] - t["planned"]["mean"]) < 0.2
    assert t["vertex_difference_um"]["max_abs"] < 1.0
    assert t["simulated"]["within_tolerance_fraction"] >= 0.98
    v = r["valve_on_time_s"]
    assert v["commanded"] == pytest.approx(v["planned"], abs=0.01)
    # reported open lags the command by (open − close delay) = 20 ms per stroke
    strokes = json.loads((out / "plan" / "report.json").read_text())["strokes"]
    assert v["planned"] - v["reported"] == pytest.approx(0.02 * strokes, abs=0.004 * strokes)
    for name in (
        "run.json",
        "execution_log.csv",
        "events.jsonl",
        "following_error.png",
        "thickness_simulated.png",
        "replay.html",
    ):
        assert (out / name).stat().st_size > 1000, name
    assert (out / "replay.html").stat().st_size > 100_000


def test_valve_is_never_open_outside_strokes(plate_run):
    out, _ = plate_run
    log = np.genfromtxt(
        out / "execution_log.csv", delimiter=",", names=True, dtype=None, encoding="utf-8"
    )
    from stack.motion.trajectory import load_trajectory

    traj = load_trajectory(out / "plan")
    run = log[log["phase"] == "run"]
    assert len(run) == len(traj.time_s)
    # commanded valve state is exactly the planned one, and the plan only opens it while the
    # gun is over a stroke (valve events are per stroke)
    assert np.array_equal(run["valve_cmd"].astype(bool), traj.valve_open)
    opened = np.flatnonzero(np.diff(traj.valve_open.astype(int)) == 1)
    assert len(opened) == len([e for e in traj.valve_events if e["open"]])
    assert not traj.valve_open[0] and not traj.valve_open[-1]
    # geometry, independent of the timing code: wherever paint leaves the gun (from the
    # opening's paint edge to the closing's: the valve's lead and lag before them) the gun is
    # at the 100 mm standoff over the plate (z = 0, painted from +z) and aims straight down;
    # the air moves between strokes retract 50 mm and never spray
    from stack.motion.robot import build_robot_model, builtin_robot_yaml

    model = build_robot_model(
        builtin_robot_yaml("paint6"), base_pose={"xyz": [-1.2, 0, -0.35], "rpy_deg": [0, 0, 0]}
    )
    flowing = np.zeros(len(traj.time_s), bool)
    events = traj.valve_events
    for on, off in zip(events[::2], events[1::2], strict=True):
        assert on.open and not off.open and on.stroke == off.stroke
        flowing |= (traj.time_s >= on.paint_edge_time_s) & (traj.time_s <= off.paint_edge_time_s)
    tcp, axis = model.tcp_points_axes(traj.q[flowing])
    assert np.abs(tcp[:, 2] - 0.100).max() < 0.002
    assert (axis @ [0, 0, -1.0]).min() > np.cos(np.radians(1.5))
    half = np.array([0.5, 0.3]) + 0.06 + 0.08  # plate half-size + spray radius + lead
    assert np.all(np.abs(tcp[:, :2]) <= half)
    tcp_air, _ = model.tcp_points_axes(traj.q[~traj.valve_open])
    assert tcp_air[:, 2].max() > 0.14  # the retract is there, and it is not painted
    events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    names = [e["event"] for e in events]
    # the plan's paint and air set-points go to the valve before anything moves
    assert names[:2] == ["setpoints", "start"] and names[-1] == "summary"


def test_estop_from_the_config_is_a_safe_stop(tmp_path, plate_run):
    plan, _ = plate_run  # the plate's plan: the fault is in the cell, not in the plan
    cfg = tmp_path / "cell.yaml"
    text = PLATE_CELL.read_text().replace(
        "sim: {backend: drake-sim, meshcat: true}",
        "sim: {backend: drake-sim, meshcat: false, faults: [{type: EStop, at_s: 6.0}]}",
    )
    cfg.write_text(text)
    out = tmp_path / "o"
    res = run_cli(str(cfg), "--trajectory", str(plan / "plan"), "--out", str(out), "--json")
    assert res.returncode == 1, res.stderr
    r = json.loads(res.stdout)
    assert not r["completed"] and r["stop_reason"] == "E-stop pressed"
    assert r["cycle_time_s"] == pytest.approx(6.0, abs=0.01)
    assert r["executor"]["final_valve_open"] is False
    assert r["executor"]["final_arm_enabled"] is False
    steps = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    stop = [e.get("step") for e in steps if e["event"] == "safe_stop"]
    assert stop[0] == "valve close sent" and "drives disabled" in stop


def test_ctrl_c_mid_run_ends_in_a_safe_stop(tmp_path):
    """A real SIGINT to a real process running in real time: the signal, the exit code and
    the safe stop are the point, so this stays a subprocess."""
    # A loaded CI host can start a cycle 40 ms late; the test is about Ctrl-C, not the watchdog.
    cell = tmp_path / "plate.yaml"
    cfg = PLATE_CELL.read_text()
    assert "executor: {watchdog_periods: 10}" in cfg
    cell.write_text(cfg.replace("watchdog_periods: 10", "watchdog_periods: 50"))
    out = tmp_path / "o"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "stack.cli",
            "run",
            str(cell),
            "--out",
            str(out),
            "--realtime",
            "--no-replay",
            "--json",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    log = out / "execution_log.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (not log.exists() or log.stat().st_size < 20_000):
        assert proc.poll() is None, proc.communicate()[1]
        time.sleep(0.2)
    assert log.exists(), "run did not start"
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 4, stderr  # interrupted: safe stop (Exit.INTERRUPTED)
    assert "Traceback" not in stderr
    r = json.loads(stdout)
    assert r["stop_reason"] == "interrupted (SIGINT)"
    assert r["executor"]["final_valve_open"] is False
    assert r["executor"]["final_arm_enabled"] is False
    assert 0 < r["cycle_time_s"] < r["planned_cycle_time_s"]


def test_trajectory_for_another_robot_is_refused(tmp_path, plate_run):
    out, _ = plate_run
    cfg = tmp_path / "cell.yaml"
    cfg.write_text(PLATE_CELL.read_text().replace("description: paint6", "description: orbit6"))
    res = run_cli(str(cfg), "--trajectory", str(out / "plan"), "--out", str(tmp_path / "o"))
    assert res.returncode == 2
    last = res.stderr.strip().splitlines()[-1]
    assert "planned for robot 'paint6', not 'orbit6'" in last


@pytest.mark.parametrize(
    "edit, told",
    [
        (  # the hood cell with the plate's plan: once an IndexError, exit 1
            lambda t: (ROOT / "sim_configs" / "hood.yaml").read_text(),
            "a plan of another cell: planned for cell 'demo-plate-cell', part 'demo:plate', "
            "not this cell's cell 'demo-hood-cell', part 'demo:hood'; plan this cell",
        ),
        (
            lambda t: t.replace("mesh: demo:plate", "mesh: demo:hood"),
            "a plan of another cell: planned for part 'demo:plate', not this cell's part "
            "'demo:hood'",
        ),
        (
            lambda t: t.replace("xyz: [-1.2, 0, -0.35]", "xyz: [-1.1, 0, -0.35]"),
            "planned with the robot at xyz [-1.2, 0.0, -0.35] m, rpy [0.0, 0.0, 0.0]°; this cell "
            "stands it at xyz [-1.1, 0.0, -0.35] m",
        ),
        (
            lambda t: t.replace("pose: {xyz: [0, 0, 0],", "pose: {xyz: [0, 0, 0.05],"),
            "planned for another part than this cell's demo:plate as placed here (its gauge "
            "points lie up to 50 mm off this part's surface: other units or another "
            "workpiece.pose)",
        ),
    ],
    ids=["another-cell", "another-part", "another-base-pose", "the-part-moved"],
)
def test_a_plan_of_another_cell_or_part_is_refused_before_it_is_read(
    tmp_path, plate_run, edit, told
):
    """Exit 2 and one line, before the plan's samples or film points are used and before a
    backend exists (nothing written in --out)."""
    out, _ = plate_run
    cfg = tmp_path / "cell.yaml"
    cfg.write_text(edit(PLATE_CELL.read_text()))
    res = run_cli(str(cfg), "--trajectory", str(out / "plan"), "--out", str(tmp_path / "o"))
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and told in lines[0], lines
    assert "Traceback" not in res.stderr and not (tmp_path / "o").exists()


def test_robot_away_from_the_start_is_refused_unless_approach(tmp_path, plate_run):
    out, _ = plate_run
    cfg = tmp_path / "cell.yaml"
    cfg.write_text(
        PLATE_CELL.read_text().replace(
            "sim: {backend: drake-sim, meshcat: true}",
            "sim: {backend: drake-sim, meshcat: false, start_q_deg: [10, 0, 0, 0, 45, 0]}",
        )
    )
    res = run_cli(str(cfg), "--trajectory", str(out / "plan"), "--out", str(tmp_path / "o"))
    assert res.returncode == 3  # the cell is not ready (Exit.NOT_READY)
    assert "from the trajectory start" in res.stderr.strip().splitlines()[-1]
    res = run_cli(
        str(cfg),
        "--trajectory",
        str(out / "plan"),
        "--out",
        str(tmp_path / "o2"),
        "--approach",
        "--json",
    )
    assert res.returncode == 0, res.stderr
    r = json.loads(res.stdout)
    assert r["completed"] and r["cycles"] > r["executor"]["planned_cycles"]


def test_bad_sim_options_are_refused_before_planning(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "run.json").write_text("{}")  # an earlier run's report stays untouched
    cfg = tmp_path / "cell.yaml"
    cfg.write_text(
        PLATE_CELL.read_text().replace(
            "sim: {backend: drake-sim, meshcat: true}",
            "sim: {backend: drake-sim, meshcat: true, options: {kp_typo: 1}}",
        )
    )
    res = run_cli(str(cfg), "--out", str(out))
    assert res.returncode == 2, res.stderr
    last = res.stderr.strip().splitlines()[-1]
    assert last.endswith(
        "cell.yaml: sim.options: unknown key 'kp_typo' (known: acceleration_feedforward, "
        "deposition_chunk_s, deposition_occlusion, drive_following_error_rad, "
        "effort_limit_scale, estop_power_off_delay_s, kd, ki, kp, meshcat_fps, "
        "unmodelled_payload_kg, valve_close_delay_s, valve_monitor_margin_s, "
        "valve_open_delay_s, workpiece_collision)"
    ), last
    assert "IK" not in res.stderr  # refused before the plan started
    assert sorted(p.name for p in out.iterdir()) == ["run.json"]


@pytest.fixture(scope="module")
def saved_plan_run(plate_run, tmp_path_factory):
    """`spraystack run --trajectory PLAN` of the plate's saved plan into the folder of an
    earlier run (its run.json and replay.html), planning forbidden: the tests of a new run
    replacing the previous one and of a saved plan not planned again share it."""
    import stack.jobs.run as run_job

    plan, _ = plate_run
    tmp = tmp_path_factory.mktemp("saved")
    out = tmp / "o"
    out.mkdir()
    (out / "run.json").write_text("{}")  # an earlier run
    (out / "replay.html").write_text("an earlier run")

    def no_replanning(*args, **kwargs):
        raise AssertionError("run --trajectory planned the part again")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(run_job, "plan_paths", no_replanning)
        mp.setattr(run_job, "check_coating", no_replanning)
        res = run_cli(
            str(PLATE_CELL), "--trajectory", str(plan / "plan"), "--out", str(out),
            "--no-replay", "--json",
        )  # fmt: skip
    return tmp, out, res


def test_a_new_run_replaces_the_previous_one(saved_plan_run):
    """run.json lists only this run's files; an earlier run's leftovers are gone."""
    tmp, out, res = saved_plan_run
    assert res.returncode == 0, res.stderr
    r = json.loads(res.stdout)
    assert "replay.html" not in r["files"] and not (out / "replay.html").exists()
    assert sorted(p.name for p in out.iterdir()) == r["files"]
    assert [p.name for p in tmp.iterdir()] == ["o"]  # nothing hidden left behind


def test_out_that_is_not_a_run_directory_is_refused_before_planning(tmp_path):
    project = tmp_path / "project"
    (project / "src").mkdir(parents=True)
    (project / "src" / "notes.txt").write_text("keep me")
    res = run_cli(str(PLATE_CELL), "--out", str(project))
    assert res.returncode == 2, res.stderr
    last = res.stderr.strip().splitlines()[-1]
    assert "holds files that are not a spray-stack run (src...)" in last, last
    assert "IK" not in res.stderr
    assert (project / "src" / "notes.txt").read_text() == "keep me"
    res = run_cli(str(PLATE_CELL), "--out", ".", cwd=tmp_path)
    assert res.returncode == 2 and "not this one or /" in res.stderr.strip().splitlines()[-1]


def test_a_refused_run_puts_the_previous_one_back(tmp_path, plate_run):
    plan, _ = plate_run
    out = tmp_path / "o"
    out.mkdir()
    (out / "run.json").write_text('{"earlier": true}')
    cfg = tmp_path / "cell.yaml"
    cfg.write_text(
        PLATE_CELL.read_text().replace(
            "sim: {backend: drake-sim, meshcat: true}",
            "sim: {backend: drake-sim, meshcat: false, start_q_deg: [10, 0, 0, 0, 45, 0]}",
        )
    )
    res = run_cli(str(cfg), "--trajectory", str(plan / "plan"), "--out", str(out))
    assert res.returncode == 3 and "from the trajectory start" in res.stderr
    assert sorted(p.name for p in out.iterdir()) == ["run.json"]
    assert json.loads((out / "run.json").read_text()) == {"earlier": True}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cell.yaml", "o"]


def test_run_of_a_saved_plan_does_not_plan_the_part_again(plate_run, saved_plan_run):
    """The plan saved its film points and prediction: `run --trajectory` only loads the
    part, and reports the same planned film as the run that planned it."""
    _, first = plate_run
    _, _, res = saved_plan_run
    assert res.returncode == 0, res.stderr
    r = json.loads(res.stdout)
    assert r["completed"] and "prediction" not in r["seconds"]
    assert r["thickness_um"]["planned"] == first["thickness_um"]["planned"]
    assert r["thickness_um"]["vertex_difference_um"]["max_abs"] < 1.0


def test_an_edited_trajectory_is_predicted_again(tmp_path, plate_run):
    """Saved film points belong to their trajectory: another file falls back to planning."""
    import shutil

    from stack.jobs.plan import FilmPoints
    from stack.motion.trajectory import load_trajectory, write_trajectory

    out, _ = plate_run
    plan = tmp_path / "plan"
    shutil.copytree(out / "plan", plan)
    traj = load_trajectory(plan)
    assert FilmPoints.load(plan, traj) is not None
    traj.q[1:-1] += 1e-7  # a different trajectory (well within every check)
    write_trajectory(plan, traj)
    assert FilmPoints.load(plan, load_trajectory(plan)) is None


def test_run_reports_paint_used_and_transfer_efficiency(plate_run):
    """Transfer efficiency of the simulated gun next to the plan's: the same program on the
    same part lays the same paint, and a flat plate painted one spray radius past its edges
    keeps well under all of what was sprayed."""
    _, r = plate_run
    planned, simulated = r["paint"]["planned"], r["paint"]["simulated"]
    assert 0.3 < simulated["transfer_efficiency"] < 0.95
    assert simulated["transfer_efficiency"] == pytest.approx(
        planned["transfer_efficiency"], rel=0.02
    )
    assert simulated["film_on_part_ml"] == pytest.approx(planned["film_on_part_ml"], rel=0.01)
    assert simulated["paint_used_ml"] >= simulated["film_sprayed_ml"] > 0
