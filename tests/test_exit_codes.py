"""One exit-code table (README "Exit codes", ``stack.errors.Exit``) that every command
follows: each command on a bad input, and each documented case, answers with its code; a
misspelled key is named as typed in every section of every shipped cell file."""

from __future__ import annotations

import json
import os
import re
import signal
import threading
from pathlib import Path

import pytest
from conftest import run_in_process

from stack.cli import SUBCOMMANDS
from stack.errors import Exit

ROOT = Path(__file__).resolve().parents[1]
PLATE = ROOT / "sim_configs" / "plate.yaml"


def cli(*args):
    return run_in_process(*args, cwd=ROOT)


def test_the_readme_table_is_the_code_table():
    text = (ROOT / "README.md").read_text()
    section = text.split("## Exit codes", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| (\d+) \| `(\w+)` \|", section, flags=re.M)
    assert [(int(c), n) for c, n in rows] == [(int(e), e.name) for e in Exit]


# -- every command on a bad input: 2, one line naming what and where ---------------------
BAD_CELL = "cell: {name: x}\nraster: {standof_mm: 100}\n"
TOLD = "raster: unknown key 'standof_mm' — did you mean 'standoff_mm'?"


def bad_input(command: str, tmp_path: Path) -> tuple[list[str], str]:
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(BAD_CELL)
    instance = tmp_path / "instance.json"
    instance.write_text('{"units": "m", "segments": [[[0, 0, 0]]]}')
    out = str(tmp_path / "out")
    return {
        "deposition": (["--radius-mm", "-5"], "--radius-mm must be a positive number, got -5"),
        "paths": (["--config", str(cfg), "--out", out], TOLD),
        "order": ([str(instance)], "instance.json"),
        "place": ([str(cfg), "--out", out], TOLD),
        "plan": ([str(cfg), "--out", out], TOLD),
        "run": ([str(cfg), "--out", out], TOLD),
        "deploy": ([str(cfg), "check", "--dir", out], TOLD),
        "virtual-cell": ([str(cfg), "--out", out], TOLD),
        "batch": ([str(cfg), "--out", out], "bad.yaml"),
    }[command]


@pytest.mark.parametrize("command", list(SUBCOMMANDS))
def test_every_command_refuses_a_bad_input_with_2_in_one_line(tmp_path, command):
    args, told = bad_input(command, tmp_path)
    res = cli(command, *args)
    assert res.returncode == Exit.REFUSED, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"spraystack {command}: error: "), lines
    assert told in lines[0], lines[0]
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command", ["plan", "batch"])
@pytest.mark.parametrize(
    ("value", "told"), [("120", "must be in [0, 100] %, got 120"), ("x", "'x' is not a number")]
)
def test_min_in_tolerance_is_a_percentage(tmp_path, command, value, told):
    res = cli(command, str(PLATE), "--out", str(tmp_path / "out"), "--min-in-tolerance", value)
    assert res.returncode == Exit.REFUSED
    assert f"spraystack {command}: error: argument --min-in-tolerance: {told}" in res.stderr
    assert not (tmp_path / "out").exists()


def test_the_installed_entry_point_answers_as_the_in_process_runner(tmp_path, monkeypatch):
    """The console script `spraystack` (the one the README runs), as a process of its own:
    the exit code and the output the in-process runner of these tests gives for the same
    argv, on a refused cell and on --help."""
    import subprocess
    import sys

    script = Path(sys.executable).with_name("spraystack")
    assert script.is_file(), script
    monkeypatch.setenv("COLUMNS", "100")  # --help wraps to the same width in both
    args, told = bad_input("plan", tmp_path)
    real = {}
    for name, argv in (("refused", ["plan", *args]), ("help", ["plan", "--help"])):
        real[name] = subprocess.run([str(script), *argv], capture_output=True, text=True, cwd=ROOT)
        here = cli(*argv)
        assert (real[name].returncode, real[name].stdout, real[name].stderr) == (
            here.returncode, here.stdout, here.stderr
        ), argv  # fmt: skip
    assert real["refused"].returncode == Exit.REFUSED
    assert told in real["refused"].stderr.strip().splitlines()[-1]
    assert real["help"].returncode == Exit.OK and "usage: spraystack plan" in real["help"].stdout


@pytest.mark.parametrize("command", list(SUBCOMMANDS))
def test_a_usage_error_is_2(command):
    res = cli(command, "--no-such-option")
    assert res.returncode == Exit.REFUSED and res.stderr.startswith("usage: spraystack")


# -- the documented cases ----------------------------------------------------------------
def _plate(tmp_path: Path, sim: str) -> Path:
    cfg = tmp_path / "cell.yaml"
    cfg.write_text(PLATE.read_text().replace("sim: {backend: drake-sim, meshcat: true}", sim))
    return cfg


def _run(planned_plate: Path, cfg: Path, tmp_path: Path, *extra):
    out = tmp_path / "run"
    res = cli("run", str(cfg), "--trajectory", str(planned_plate), "--out", str(out),
              "--no-replay", "--json", *extra)  # fmt: skip
    report = json.loads((out / "run.json").read_text()) if (out / "run.json").exists() else None
    return res, report


def test_0_a_completed_run(tmp_path, planned_plate):
    cfg = _plate(tmp_path, "sim: {backend: drake-sim, meshcat: false}")
    res, r = _run(planned_plate, cfg, tmp_path)
    assert res.returncode == Exit.OK, res.stderr
    assert r["completed"] and not r["executor"]["final_valve_open"]


def test_1_a_safe_stop_after_a_fault(tmp_path, planned_plate):
    cfg = _plate(tmp_path, "sim: {backend: drake-sim, meshcat: false, "
                 "faults: [{kind: estop, at_s: 1.0}]}")  # fmt: skip
    res, r = _run(planned_plate, cfg, tmp_path)
    assert res.returncode == Exit.SAFE_STOP, res.stderr
    assert r["stop_reason"] == "E-stop pressed" and not r["executor"]["final_valve_open"]


def test_2_a_plan_of_another_cell(tmp_path, planned_plate):
    res, r = _run(planned_plate, ROOT / "sim_configs" / "hood.yaml", tmp_path)
    assert res.returncode == Exit.REFUSED and r is None
    assert "a plan of another cell" in res.stderr.strip().splitlines()[-1]


def test_3_the_cell_not_ready(tmp_path, planned_plate):
    cfg = _plate(tmp_path, "sim: {backend: drake-sim, meshcat: false, "
                 "start_q_deg: [10, 0, 0, 0, 45, 0]}")  # fmt: skip
    res, _ = _run(planned_plate, cfg, tmp_path)
    assert res.returncode == Exit.NOT_READY, res.stderr
    assert "from the trajectory start" in res.stderr.strip().splitlines()[-1]


def test_4_a_program_interrupted(tmp_path, planned_plate):
    """SIGINT mid-program (as Ctrl-C or a service manager's stop): the executor's safe stop,
    then 4 — not 1, which a PLC reads as a fault."""
    cfg = _plate(tmp_path, "sim: {backend: drake-sim, meshcat: false}")
    log = tmp_path / "run" / "execution_log.csv"

    def interrupt():
        while not (log.exists() and log.stat().st_size > 5000):
            if stop.wait(0.05):
                return
        os.kill(os.getpid(), signal.SIGINT)

    stop = threading.Event()
    sender = threading.Thread(target=interrupt, daemon=True)
    sender.start()
    try:
        res, r = _run(planned_plate, cfg, tmp_path)
    finally:
        stop.set()
        sender.join()
    assert res.returncode == Exit.INTERRUPTED, res.stderr
    assert r["stop_reason"] == "interrupted (SIGINT)" and not r["executor"]["final_valve_open"]


def test_5_a_stop_not_confirmed_safe(tmp_path, planned_plate, monkeypatch):
    """A valve whose needle stays open once it has opened (the simulated cell cannot stage
    that fault itself): the stop cannot be confirmed safe."""
    from stack.sim.devices import ValveModel

    drive = ValveModel._drive

    def stuck_open(self, t):
        if not (self.flowing and not (self.commanded and self.power)):
            drive(self, t)

    monkeypatch.setattr(ValveModel, "_drive", stuck_open)
    cfg = _plate(tmp_path, "sim: {backend: drake-sim, meshcat: false}")
    res, r = _run(planned_plate, cfg, tmp_path)
    assert res.returncode == Exit.UNSAFE_END, res.stderr
    assert r["executor"]["final_valve_open"]
    assert "WARNING: the spray valve is not confirmed closed" in res.stderr


def test_6_a_check_that_fails(tmp_path, planned_plate):
    cfg = tmp_path / "cell.yaml"
    cfg.write_text(PLATE.read_text().replace(
        "sim: {backend: drake-sim, meshcat: true}",
        "hardware:\n  arm: {driver: fake}\n  valve: {driver: fake}\n  io: {driver: fake}",
    ))  # fmt: skip
    res = cli("deploy", str(cfg), "check", "--dir", str(tmp_path / "d"),
              "--trajectory", str(planned_plate))  # fmt: skip
    assert res.returncode == Exit.CHECK_FAILED, res.stdout + res.stderr
    assert "✗ program  trajectory" in res.stdout  # planned for another cell config


def test_8_place_finds_nothing(tmp_path, monkeypatch):
    from robots_in_code import panel_cell, xarm6_like

    monkeypatch.setenv("SPRAYSTACK_CACHE", str(tmp_path / "cache"))
    far = (
        "{xyz: [3, 3, 0], rpy_deg: [0, 0, 0]}\n  place: {candidates: 8, refine: 0, "
        "refine_rounds: 0, sample_poses: 8, dense_poses: 10, x_m: [2, 3], y_m: [2, 3]}"
    )
    cfg = panel_cell(tmp_path / "cell", xarm6_like(tmp_path), far)
    res = cli("place", str(cfg), "--out", str(tmp_path / "place"))
    assert res.returncode == Exit.NOT_FOUND, res.stderr
    assert "no base pose that `spraystack plan` accepts" in res.stderr.strip().splitlines()[-1]


def test_130_ctrl_c_before_a_program(tmp_path, monkeypatch):
    import stack.jobs.plan as plan_job

    def ctrl_c(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(plan_job, "plan_cell", ctrl_c)
    res = cli("plan", str(PLATE), "--out", str(tmp_path / "plan"))
    assert res.returncode == Exit.CANCELLED == 130
    assert res.stderr.strip().splitlines()[-1] == "spraystack plan: interrupted"


# -- misspelled keys: named as typed in every section of every shipped cell --------------
def _keys(data, path=()):
    if isinstance(data, dict):
        for k, v in data.items():
            yield path, k
            yield from _keys(v, (*path, k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            yield from _keys(v, (*path, i))


#: mappings whose keys are names the user chooses, not keys of a model (checked later
#: against the robot, or handed to python-can as they are)
FREE_KEYS = {("hardware", "arm", "joints"), ("hardware", "arm", "bus"),
             ("virtual_cell", "replaces", "arm", "bus")}  # fmt: skip


def test_a_misspelled_key_is_named_as_typed_in_every_section():
    from stack.errors import ConfigError
    from stack.scenario import load_yaml, parse_scenario

    checked, wrong = 0, []
    for path in sorted((ROOT / "sim_configs").glob("*.yaml")):
        data = load_yaml(path)
        if "template" in data and "parts" in data:
            continue  # a part catalogue (`spraystack batch`): tests/test_batch.py
        for where, key in _keys(data):
            if tuple(p for p in where if not isinstance(p, int)) in FREE_KEYS:
                continue
            d = json.loads(json.dumps(data))  # no shared YAML anchors
            node = d
            for p in where:
                node = node[p]
            typo = key[:-1] if len(key) > 4 else key + "x"
            node[typo] = node.pop(key)
            checked += 1
            try:
                parse_scenario(d, path.name, path.parent)
                wrong.append(f"{path.name}: {typo} accepted")
            except ConfigError as exc:
                at = ".".join(map(str, where))
                told = f"{at + ': ' if at else ''}unknown key {typo!r} — did you mean {key!r}?"
                if told not in str(exc):
                    wrong.append(f"{path.name}: {exc}")
    assert checked > 200 and not wrong, "\n".join(wrong)
