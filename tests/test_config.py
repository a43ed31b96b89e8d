"""The cell scenario: one validation system, strict types, non-finite values, duplicate keys,
misspelled keys named as typed, sim checks; every case checked on the model (no planning)."""

from pathlib import Path

import pytest

from stack.errors import ConfigError
from stack.hal.faults import FaultKind, FaultSpec
from stack.motion.options import IKOptions, TimingOptions
from stack.scenario import Scenario, load_scenario, load_yaml, parse_scenario, parse_section
from stack.sim.options import SimOptions

ROOT = Path(__file__).resolve().parents[1]
PLATE_CELL = ROOT / "sim_configs" / "plate.yaml"
NUMBER = "Input should be a valid number"
FINITE = "Input should be a finite number"
AT_MOST = "Input should be less than or equal to"


def cell(tmp_path, text: str) -> Scenario:
    path = tmp_path / "cell.yaml"
    path.write_text(text)
    return parse_scenario(load_yaml(path), "cell.yaml", tmp_path)


def refused(tmp_path, text: str) -> str:
    with pytest.raises(ConfigError) as exc:
        cell(tmp_path, text)
    message = str(exc.value)
    assert "\n" not in message
    return message


@pytest.mark.parametrize("name", ["plate", "hood", "compound", "hood_can", "hood_plc"])
def test_shipped_cells_parse(name):
    cfg = load_scenario(ROOT / "sim_configs" / f"{name}.yaml")
    assert cfg.planner.timing.control_period_s == 0.004
    assert isinstance(cfg.planner.timing, TimingOptions)  # the stage's own model


# ------------------------------------------------------------------ stage options are the config
def test_options_accept_ints_for_floats_lists_for_tuples_and_none(tmp_path):
    c = cell(tmp_path, "planner: {ik: {angle_tol_deg: 2, cost_weights: [1, 2, 3.5]}}\n")
    assert c.planner.ik.angle_tol_deg == 2.0 and isinstance(c.planner.ik.angle_tol_deg, float)
    assert c.planner.ik.cost_weights == (1.0, 2.0, 3.5)
    c = cell(tmp_path, "planner: {timing: {air_tcp_speed_m_s: null}}\n")
    assert c.planner.timing.air_tcp_speed_m_s is None
    c = cell(
        tmp_path,
        "sim: {options: {kp: [100, 100, 100, 100, 100, 100]}, faults: [{kind: estop, at_s: 1}]}\n",
    )
    assert c.hardware.arm.options.kp == (100.0,) * 6
    assert c.hardware.arm.faults == [FaultSpec(kind=FaultKind.ESTOP, at_s=1.0)]


@pytest.mark.parametrize(
    "text, message",
    [
        (
            "planner: {timing: {control_period_s: abc}}",
            f"planner.timing.control_period_s: {NUMBER}, got 'abc'",
        ),
        (
            'planner: {timing: {control_period_s: "0.004"}}',
            f"planner.timing.control_period_s: {NUMBER}",
        ),
        ("planner: {timing: {limit_margin: .inf}}", f"planner.timing.limit_margin: {FINITE}"),
        (
            "planner: {timing: {allow_failed_poses: 1}}",
            "planner.timing.allow_failed_poses: Input should be a valid",
        ),
        (
            "planner: {ik: {restarts: 1.5}}",
            "planner.ik.restarts: Input should be a valid integer, got 1.5",
        ),
        ("planner: {ik: {cost_weights: [1, x]}}", f"planner.ik.cost_weights.1: {NUMBER}, got 'x'"),
        ("planner: {ik: {min_distance_m: .nan}}", f"planner.ik.min_distance_m: {FINITE}"),
        ("sim: {options: {kp: abc}}", f"sim.options.kp: {NUMBER}"),
        (
            "sim: {options: {effort_limit_scale: 0}}",
            "sim.options.effort_limit_scale: Input should be greater than 0",
        ),
        ("sim: {faults: [{kind: joint_lag}]}", "sim.faults.0: fault 'joint_lag' needs joint"),
        (
            "planner: {ik: {angle_tol: 1}}",
            "planner.ik: unknown key 'angle_tol' — did you mean 'angle_tol_deg'?",
        ),
    ],
)
def test_options_are_type_checked(tmp_path, text, message):
    msg = refused(tmp_path, text + "\n")
    assert msg.startswith(f"cell.yaml: {message}"), msg


def test_planner_options_are_checked_at_parse(tmp_path):
    msg = refused(tmp_path, "planner: {timing: {control_period_s: abc}}\n")
    assert msg == f"cell.yaml: planner.timing.control_period_s: {NUMBER}, got 'abc'"
    cfg = cell(tmp_path, "planner: {ik: {seed: 3}, timing: {speed_margin: 1}}\n")
    assert cfg.planner.ik == IKOptions(seed=3)
    msg = refused(tmp_path, "planner: {timing: {allow_failed_poses: true}}\n")
    assert msg.startswith(
        "cell.yaml: planner.timing.allow_failed_poses: a plan paints every pose or refuses"
    ), msg


# ------------------------------------------------------------------ misspelled keys, as typed
@pytest.mark.parametrize(
    "text, message",
    [
        (
            "executor: {folowing_error_deg: 2}",
            "executor: unknown key 'folowing_error_deg' — did you mean 'following_error_deg'?",
        ),
        (
            "raster: {standof_mm: 90}",
            "raster: unknown key 'standof_mm' — did you mean 'standoff_mm'?",
        ),
        ("cel: {name: x}", "unknown key 'cel' — did you mean 'cell'?"),
        ("paint: {radius: 60}", "paint: unknown key 'radius' — did you mean 'radius_mm'?"),
        ("raster: {zzz: 1}", "raster: unknown key 'zzz' (known: angle_step_deg, direction,"),
    ],
)
def test_misspelled_keys_are_named_as_typed(tmp_path, text, message):
    msg = refused(tmp_path, text + "\n")
    assert msg.startswith(f"cell.yaml: {message}"), msg


def test_a_misspelled_driver_key_is_named_not_the_key_it_hides(tmp_path):
    text = (ROOT / "sim_configs" / "hood_can.yaml").read_text()
    text = text.replace(
        "gear_ratio: 120, sign: 1, zero_counts: 0}\n      joint_2",
        "gear_ration: 120, sign: 1, zero_counts: 0}\n      joint_2",
        1,
    )
    msg = refused(tmp_path, text)
    assert msg == (
        "cell.yaml: hardware.arm.joints.joint_1: unknown key 'gear_ration' — did you mean "
        "'gear_ratio'?"
    ), msg


def test_a_missing_hardware_role_is_named(tmp_path):
    text = "hardware:\n  arm: {driver: fake}\n  io: {driver: fake}\n"
    assert refused(tmp_path, text) == (
        "cell.yaml: hardware.valve: required, {driver: NAME, <its options>}"
    )
    text = "hardware:\n  arm: {driver: fake}\n  valv: {driver: fake}\n  io: {driver: fake}\n"
    assert (
        refused(tmp_path, text) == "cell.yaml: hardware: unknown key 'valv' — did you mean 'valve'?"
    )


def test_a_section_checked_on_its_own(tmp_path):
    from stack.motion.options import PlaceOptions

    with pytest.raises(ConfigError) as exc:
        parse_section(PlaceOptions, {"mounts": ["roof"]}, "--mounts")
    assert str(exc.value).startswith("--mounts: mounts.0: Input should be 'floor', 'wall'")


def test_paths_are_resolved_against_the_config_file(tmp_path):
    sub = tmp_path / "cells"
    sub.mkdir()
    (sub / "cell.yaml").write_text(
        "workpiece: {mesh: parts/panel.stl}\ndeploy: {trajectory: t.npz}\n"
    )
    c = load_scenario(sub / "cell.yaml")
    assert c.workpiece.mesh == str(sub / "parts" / "panel.stl")
    assert c.deploy.trajectory == str(sub / "t.npz")
    assert c.workpiece.model_copy().mesh == c.workpiece.mesh
    assert parse_scenario({"workpiece": {"mesh": "demo:hood"}}).workpiece.mesh == "demo:hood"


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
        ("sim: {options: {kp: abc}}", f"sim.options.kp: {NUMBER}"),
        ("sim: {options: {kp: [1, x]}}", f"sim.options.kp.1: {NUMBER}"),
        ("sim: {options: {kpp: 1}}", "sim.options: unknown key 'kpp' — did you mean 'kp'?"),
        (
            "sim: {options: {meshcat_fps: 0}}",
            "sim.options.meshcat_fps: Input should be greater than 0",
        ),
        ("sim: {options: {time_step_s: 0.002}}", "sim.options: unknown key 'time_step_s'"),
        (
            "sim: {faults: [{type: EStp}]}",
            "sim.faults.0.kind: Input should be 'estop', 'door_open'",
        ),
        ("sim: {faults: [{at_s: 1}]}", "sim.faults.0.kind: required"),
        (
            "sim: {faults: [{type: EStop}, {type: EStop, at: 1}]}",
            "sim.faults.1: unknown key 'at' — did you mean 'at_s'?",
        ),
        ("sim: {faults: [{type: EStop, at_s: soon}]}", f"sim.faults.0.at_s: {NUMBER}"),
        ("sim: {faults: [{type: EStop, at_s: .inf}]}", f"sim.faults.0.at_s: {FINITE}"),
        (
            "sim: {faults: [{type: JointLag, at_s: 1}]}",
            "sim.faults.0: fault 'joint_lag' needs joint",
        ),
        (
            "sim: {faults: [{kind: tpdo_drop, joint: j}]}",
            "sim.faults: fault 0 (tpdo_drop): the simulated cell cannot stage it",
        ),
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
    c = cell(tmp_path, text)
    assert c.is_shorthand and c.devices()["arm"] == c.devices()["io"]
    assert c.hardware.arm.faults[1] == FaultSpec(kind="joint_stick", joint=2)
    assert c.hardware.arm.options == SimOptions(kp=(900.0,) * 6, ki=0.0, unmodelled_payload_kg=2.0)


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
    assert cell(tmp_path, text).hardware.arm.time_step_s == 0.002
    text = "hardware:\n  arm: &s {driver: drake-sim, time_step_s: 0.003}\n  valve: *s\n  io: *s\n"
    assert refused(tmp_path, text).endswith(
        "0.004 s is not an integer multiple of hardware.arm.time_step_s (0.003 s)"
    )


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
def test_cli_refuses_bad_cells_before_planning(tmp_path, cli, old, new, message):
    text = PLATE_CELL.read_text()
    assert old in text
    cfg = tmp_path / "cell.yaml"
    cfg.write_text(text.replace(old, new))
    out = tmp_path / "o"
    res = cli("plan", str(cfg), "--out", str(out), cwd=ROOT)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("spraystack plan: error:"), res.stderr
    assert str(cfg) in lines[0] and message in lines[0], res.stderr
    assert not out.exists()


def test_exponent_floats_without_a_dot_are_numbers(tmp_path):
    """PyYAML (YAML 1.1) reads `4e-3` as a string; an engineer means 0.004 s."""
    c = cell(tmp_path, "planner: {timing: {control_period_s: 4e-3}}\n")
    assert c.planner.timing.control_period_s == 0.004
    p = tmp_path / "x.yaml"
    p.write_text("a: 1e5\nb: 12\nc: abc\nd: -2.5E-2\n")
    assert load_yaml(p) == {"a": 1e5, "b": 12, "c": "abc", "d": -0.025}
