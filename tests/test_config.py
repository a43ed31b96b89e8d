"""Cell config validation: option dataclasses, non-finite values, duplicate keys, sim checks."""

import math
import subprocess
import sys
from pathlib import Path

import pytest

from stack.config import CellConfig, load_yaml, options_from, parse_config
from stack.errors import ConfigError
from stack.motion.kinematics import IKOptions
from stack.motion.timing import TimingOptions
from stack.sim.faults import EStop, JointLag
from stack.sim.options import SimOptions

ROOT = Path(__file__).resolve().parents[1]
PLATE_CELL = ROOT / "sim_configs" / "plate.yaml"
NUMBER = "Input should be a valid number"
FINITE = "Input should be a finite number"
AT_MOST = "Input should be less than or equal to"


def cell(tmp_path, text: str) -> CellConfig:
    path = tmp_path / "cell.yaml"
    path.write_text(text)
    return parse_config(load_yaml(path), CellConfig, "cell.yaml")


def refused(tmp_path, text: str) -> str:
    with pytest.raises(ConfigError) as exc:
        cell(tmp_path, text)
    message = str(exc.value)
    assert "\n" not in message
    return message


@pytest.mark.parametrize("name", ["plate", "hood", "compound"])
def test_shipped_cells_parse(name):
    path = ROOT / "sim_configs" / f"{name}.yaml"
    cfg = parse_config(load_yaml(path), CellConfig, str(path))
    assert options_from(TimingOptions, cfg.planner.timing, "t").control_period_s == 0.004


# ------------------------------------------------------------------ options dataclasses
def test_options_accept_ints_for_floats_lists_for_tuples_and_none():
    opt = options_from(IKOptions, {"angle_tol_deg": 2, "cost_weights": [1, 2, 3.5]}, "planner.ik")
    assert opt.angle_tol_deg == 2.0 and isinstance(opt.angle_tol_deg, float)
    assert opt.cost_weights == (1.0, 2.0, 3.5)
    assert options_from(TimingOptions, {"air_tcp_speed_m_s": None}, "t").air_tcp_speed_m_s is None
    sim = options_from(SimOptions, {"kp": [100] * 6, "faults": (EStop(at_s=1),)}, "sim.options")
    assert sim.kp == (100.0,) * 6 and sim.faults == (EStop(at_s=1.0),)


@pytest.mark.parametrize(
    "cls, values, message",
    [
        (TimingOptions, {"control_period_s": "abc"}, f"t.control_period_s: {NUMBER}, got 'abc'"),
        (TimingOptions, {"control_period_s": "0.004"}, f"t.control_period_s: {NUMBER}"),
        (TimingOptions, {"limit_margin": math.inf}, f"t.limit_margin: {FINITE}"),
        (TimingOptions, {"allow_failed_poses": 1}, "t.allow_failed_poses: Input should be a valid"),
        (IKOptions, {"restarts": 1.5}, "t.restarts: Input should be a valid integer, got 1.5"),
        (IKOptions, {"cost_weights": [1, "x"]}, f"t.cost_weights.1: {NUMBER}, got 'x'"),
        (IKOptions, {"min_distance_m": math.nan}, f"t.min_distance_m: {FINITE}"),
        (SimOptions, {"kp": "abc"}, f"t.kp: {NUMBER}, got 'abc'"),
        (SimOptions, {"effort_limit_scale": 0}, "t.effort_limit_scale must be > 0"),
        (JointLag, {}, "t.joint: required"),
        (IKOptions, {"angle_tol": 1}, "t: unknown keys ['angle_tol']"),
    ],
)
def test_options_are_type_checked(cls, values, message):
    with pytest.raises(ConfigError) as exc:
        options_from(cls, values, "t")
    assert str(exc.value).startswith(message), str(exc.value)


def test_planner_options_are_checked_at_parse(tmp_path):
    msg = refused(tmp_path, "planner: {timing: {control_period_s: abc}}\n")
    assert msg == f"cell.yaml: planner.timing.control_period_s: {NUMBER}, got 'abc'"
    msg = refused(tmp_path, "planner: {ik: {angle_tol: 1}}\n")
    assert msg.startswith("cell.yaml: planner.ik: unknown keys ['angle_tol']")
    cfg = cell(tmp_path, "planner: {ik: {seed: 3}, timing: {speed_margin: 1}}\n")
    assert cfg.planner.ik == {"seed": 3}


# ------------------------------------------------------------------ non-finite / bounds
@pytest.mark.parametrize(
    "text, message",
    [
        ("executor: {following_error_deg: .inf}", f"executor.following_error_deg: {FINITE}"),
        ("executor: {following_error_deg: 31}", f"executor.following_error_deg: {AT_MOST} 30"),
        ("executor: {start_tolerance_deg: 6}", f"executor.start_tolerance_deg: {AT_MOST} 5"),
        ("executor: {watchdog_periods: 51}", f"executor.watchdog_periods: {AT_MOST} 50"),
        ("executor: {watchdog_periods: .nan}", f"executor.watchdog_periods: {FINITE}"),
        ("paint: {radius_mm: .inf}", f"paint.radius_mm: {FINITE}"),
        ("robot: {base_pose: {xyz: [0, .nan, 0]}}", f"robot.base_pose.xyz.1: {FINITE}"),
    ],
)
def test_non_finite_and_out_of_bound_values_are_refused(tmp_path, text, message):
    assert refused(tmp_path, text + "\n") == f"cell.yaml: {message}"


def test_bounds_are_inclusive(tmp_path):
    text = "executor: {following_error_deg: 30, start_tolerance_deg: 5, watchdog_periods: 50}\n"
    assert cell(tmp_path, text).executor.following_error_deg == 30


# ------------------------------------------------------------------ duplicate keys
def test_duplicate_keys_are_refused_at_any_depth(tmp_path):
    path = tmp_path / "cell.yaml"
    text = "sim: {faults: [{type: EStop, at_s: 6}]}\ncell: {name: a}\nsim: {meshcat: false}\n"
    assert refused(tmp_path, text) == f"{path}:3: duplicate key 'sim' (first at line 1)"
    text = "planner:\n  timing:\n    control_period_s: 0.004\n    control_period_s: 0.008\n"
    msg = refused(tmp_path, text)
    assert msg == f"{path}:4: duplicate key 'control_period_s' (first at line 3)"
    text = "sim:\n  faults:\n    - type: EStop\n      at_s: 1\n      at_s: 2\n"
    assert refused(tmp_path, text) == f"{path}:5: duplicate key 'at_s' (first at line 4)"


def test_yaml_merge_keys_may_be_overridden(tmp_path):
    path = tmp_path / "a.yaml"
    path.write_text(
        "x: &p {xyz: [0, 0, 0], rpy_deg: [0, 0, 0]}\npose:\n  <<: *p\n  xyz: [1, 0, 0]\n"
    )
    assert load_yaml(path)["pose"] == {"xyz": [1, 0, 0], "rpy_deg": [0, 0, 0]}


# ------------------------------------------------------------------ sim section at parse time
@pytest.mark.parametrize(
    "text, message",
    [
        ("sim: {options: {kp: abc}}", f"sim.options.kp: {NUMBER}, got 'abc'"),
        ("sim: {options: {kp: [1, x]}}", f"sim.options.kp.1: {NUMBER}, got 'x'"),
        ("sim: {options: {kpp: 1}}", "sim.options: unknown keys ['kpp']"),
        ("sim: {options: {meshcat_fps: 0}}", "sim.options.meshcat_fps must be > 0, got 0"),
        ("sim: {options: {time_step_s: 0.002}}", "sim.options.time_step_s: set sim.time_step_s"),
        ("sim: {faults: [{type: EStp}]}", "sim.faults.0.type: must be one of ['DoorOpen', 'EStop'"),
        ("sim: {faults: [{at_s: 1}]}", "sim.faults.0.type: must be one of"),
        (
            "sim: {faults: [{type: EStop}, {type: EStop, at: 1}]}",
            "sim.faults.1: unknown keys ['at']",
        ),
        ("sim: {faults: [{type: EStop, at_s: soon}]}", f"sim.faults.0.at_s: {NUMBER}"),
        ("sim: {faults: [{type: EStop, at_s: .inf}]}", f"sim.faults.0.at_s: {FINITE}"),
        ("sim: {faults: [{type: JointLag, at_s: 1}]}", "sim.faults.0.joint: required"),
        ("sim: {backend: drake}", "sim.backend: unknown backend 'drake' (known: drake-sim, fake)"),
    ],
)
def test_sim_options_and_faults_are_checked_at_parse(tmp_path, text, message):
    msg = refused(tmp_path, text + "\n")
    assert msg.startswith(f"cell.yaml: {message}"), msg


def test_valid_sim_section(tmp_path):
    text = (
        "sim:\n  options: {kp: [900, 900, 900, 900, 900, 900], ki: 0, unmodelled_payload_kg: 2}\n"
        "  faults: [{type: JointLag, joint: joint_1, at_s: 1}, {type: JointStick, joint: 2}]\n"
    )
    assert cell(tmp_path, text).sim.faults[1] == {"type": "JointStick", "joint": 2}


# ------------------------------------------------------------------ control period vs sim step
def test_control_period_must_be_a_multiple_of_the_sim_step(tmp_path):
    msg = refused(tmp_path, "planner: {timing: {control_period_s: 0.0025}}\n")
    assert msg == (
        "cell.yaml: planner.timing.control_period_s: 0.0025 s is not an integer multiple of "
        "sim.time_step_s (0.001 s)"
    )
    msg = refused(tmp_path, "sim: {time_step_s: 0.003}\n")  # against TimingOptions' default
    default = TimingOptions().control_period_s
    assert msg.endswith(f"{default} s is not an integer multiple of sim.time_step_s (0.003 s)")
    msg = refused(tmp_path, "planner: {timing: {control_period_s: 0.0005}}\n")
    assert "0.0005 s is not an integer multiple" in msg
    text = "planner: {timing: {control_period_s: 0.006}}\nsim: {time_step_s: 0.002}\n"
    assert cell(tmp_path, text).sim.time_step_s == 0.002


# ------------------------------------------------------------------ CLI
@pytest.mark.parametrize(
    "old, new, message",
    [
        (
            "control_period_s: 0.004",
            "control_period_s: 0.0025",
            "planner.timing.control_period_s: 0.0025 s is not an integer multiple",
        ),
        (
            "control_period_s: 0.004",
            "control_period_s: abc",
            f"planner.timing.control_period_s: {NUMBER}, got 'abc'",
        ),
        ("meshcat: true}", "meshcat: true, options: {kp: abc}}", f"sim.options.kp: {NUMBER}"),
        ("meshcat: true}", "meshcat: true}\nsim: {faults: []}", "duplicate key 'sim' (first at"),
        ("{watchdog_periods: 10}", "{following_error_deg: .inf}", "following_error_deg: " + FINITE),
    ],
)
def test_cli_refuses_bad_cells_before_planning(tmp_path, old, new, message):
    text = PLATE_CELL.read_text()
    assert old in text
    cfg = tmp_path / "cell.yaml"
    cfg.write_text(text.replace(old, new))
    out = tmp_path / "o"
    res = subprocess.run(
        [sys.executable, "-m", "stack.cli", "plan", str(cfg), "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("spraystack plan: error:"), res.stderr
    assert str(cfg) in lines[0] and message in lines[0], res.stderr
    assert not out.exists()


def test_exponent_floats_without_a_dot_are_numbers(tmp_path):
    """PyYAML (YAML 1.1) reads `4e-3` as a string; an engineer means 0.004 s."""
    c = cell(tmp_path, "planner: {timing: {control_period_s: 4e-3}}\n")
    assert options_from(TimingOptions, c.planner.timing, "planner.timing").control_period_s == 0.004
    p = tmp_path / "x.yaml"
    p.write_text("a: 1e5\nb: 12\nc: abc\nd: -2.5E-2\n")
    assert load_yaml(p) == {"a": 1e5, "b": 12, "c": "abc", "d": -0.025}
