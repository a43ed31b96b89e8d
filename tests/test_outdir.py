"""--out of every command: new, empty or an earlier output of the same command; nothing else
is ever moved or deleted; unwritable or `.` refused in one line before any work."""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import pytest
from conftest import run_in_process

from stack.errors import ConfigError
from stack.jobs.outdir import RunDirectory, check_output_directory, staged_output

ROOT = Path(__file__).resolve().parents[1]
PLATE_CELL = ROOT / "sim_configs" / "plate.yaml"
COMMANDS = {
    "paths": ["demo:plate"],
    "plan": [str(PLATE_CELL)],
    "run": [str(PLATE_CELL), "--no-replay"],
    "place": [str(PLATE_CELL)],
}


def cli(command, *args, cwd=ROOT):
    return run_in_process(command, *COMMANDS[command], *args, cwd=cwd)


def read_only_dir(tmp_path: Path) -> Path:
    """A folder nobody may write in: chmod for a user, sysfs for root (root ignores modes)."""
    if os.geteuid() == 0:
        if not Path("/sys/kernel").is_dir():
            pytest.skip("needs /sys to have a folder root cannot write in")
        return Path("/sys/kernel")
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o555)
    return d


def user_folder(tmp_path: Path) -> Path:
    d = tmp_path / "thesis"
    d.mkdir()
    (d / "thesis.txt").write_text("three years")
    (d / "data.csv").write_text("1,2,3\n")
    return d


def assert_untouched(d: Path) -> None:
    assert (d / "thesis.txt").read_text() == "three years"
    assert (d / "data.csv").read_text() == "1,2,3\n"
    assert sorted(p.name for p in d.iterdir()) == ["data.csv", "thesis.txt"]
    assert not [p for p in d.parent.iterdir() if p.name.startswith(".")]


def one_line_error(res, command, text):
    assert res.returncode == 2, res.stderr
    lines = [x for x in res.stderr.strip().splitlines() if "spraystack" in x]
    assert len(lines) == 1 and lines[0].startswith(f"spraystack {command}: error:"), res.stderr
    assert text in lines[0], lines[0]
    assert "Traceback" not in res.stderr and "IK" not in res.stderr  # refused before work


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_user_files_are_never_touched(tmp_path, command):
    d = user_folder(tmp_path)
    t0 = time.perf_counter()
    res = cli(command, "--out", str(d))
    one_line_error(res, command, f"holds files that are not a spray-stack {command} (data.csv")
    assert time.perf_counter() - t0 < 30  # before any planning (wide margin for a loaded host)
    assert_untouched(d)


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_file_is_not_replaced_by_a_folder(tmp_path, command):
    f = tmp_path / "result"
    f.write_text("mine")
    res = cli(command, "--out", str(f))
    one_line_error(res, command, "exists and is not a directory")
    assert f.read_text() == "mine" and sorted(p.name for p in tmp_path.iterdir()) == ["result"]


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_read_only_and_dot_are_refused_up_front(tmp_path, command):
    ro = read_only_dir(tmp_path)
    res = cli(command, "--out", str(ro / "out"))
    one_line_error(res, command, "cannot write in")
    res = cli(command, "--out", ".", cwd=tmp_path)
    one_line_error(res, command, "not this one or /")
    res = cli(command, "--out", "..", cwd=tmp_path)
    one_line_error(res, command, "not this one or /")


def test_the_output_of_another_command_is_refused(tmp_path, paths_plate):
    out = tmp_path / "o"
    shutil.copytree(paths_plate[0], out)  # what `spraystack paths --out o` wrote
    before = sorted(p.name for p in out.iterdir())
    res = cli("plan", "--out", str(out))
    one_line_error(res, "plan", "(it is a paths output)")
    assert sorted(p.name for p in out.iterdir()) == before


def test_paths_replaces_its_own_earlier_output(tmp_path, paths_plate):
    out = tmp_path / "o"
    shutil.copytree(paths_plate[0], out)  # an earlier `spraystack paths --out o`
    (out / "summary.json").write_text("{}")
    res = cli("paths", "--out", str(out), "--json")
    assert res.returncode == 0, res.stderr
    written = json.loads((out / "summary.json").read_text())
    assert written["poses"] == json.loads(res.stdout)["poses"]  # this run's, not the "{}"
    assert [p.name for p in tmp_path.iterdir()] == ["o"]  # no hidden staging left behind


# ---------------------------------------------------------------- the helper itself


def test_check_accepts_new_empty_and_own_output(tmp_path):
    assert check_output_directory(tmp_path / "a" / "b", "plan") == (tmp_path / "a" / "b")
    (tmp_path / "empty").mkdir()
    check_output_directory(tmp_path / "empty", "run")
    own = tmp_path / "own"
    own.mkdir()
    (own / "report.json").write_text("{}")
    (own / "joints.png").write_text("")
    check_output_directory(own, "plan")
    with pytest.raises(ConfigError, match="not a spray-stack run"):
        check_output_directory(own, "run")
    (own / "notes.md").write_text("mine")  # one user file makes it not an output any more
    with pytest.raises(ConfigError, match=r"not a spray-stack plan \(notes.md"):
        check_output_directory(own, "plan")


def test_a_run_output_with_a_foreign_file_in_its_plan_is_refused(tmp_path):
    out = tmp_path / "run"
    (out / "plan").mkdir(parents=True)
    (out / "run.json").write_text("{}")
    (out / "plan" / "report.json").write_text("{}")
    check_output_directory(out, "run")
    (out / "plan" / "mine.txt").write_text("x")
    with pytest.raises(ConfigError, match="not a spray-stack run"):
        check_output_directory(out, "run")


def test_staged_output_replaces_only_its_own_and_keeps_user_siblings(tmp_path):
    out = tmp_path / "o"
    for name in (".o.old", ".o.previous"):  # a user's hidden folders of those names
        (tmp_path / name).mkdir()
        (tmp_path / name / "keep.txt").write_text("keep")
    with staged_output(out, "plan") as tmp:
        (tmp / "report.json").write_text("1")
    with staged_output(out, "plan") as tmp:
        (tmp / "report.json").write_text("2")
    assert (out / "report.json").read_text() == "2"
    with pytest.raises(RuntimeError), staged_output(out, "plan") as tmp:
        (tmp / "report.json").write_text("3")
        raise RuntimeError("planning failed")
    assert (out / "report.json").read_text() == "2"
    with RunDirectory(tmp_path / "r") as run:
        (run.out / "run.json").write_text("{}")
    with RunDirectory(tmp_path / "r") as run:
        run.executed = True
    assert sorted(p.name for p in tmp_path.iterdir()) == [".o.old", ".o.previous", "o", "r"]
    for name in (".o.old", ".o.previous"):
        assert (tmp_path / name / "keep.txt").read_text() == "keep"


def test_a_refused_run_puts_the_earlier_one_back(tmp_path):
    out = tmp_path / "r"
    out.mkdir()
    (out / "run.json").write_text("earlier")
    with pytest.raises(ConfigError), RunDirectory(out):
        raise ConfigError("refused before moving")
    assert (out / "run.json").read_text() == "earlier"
    assert [p.name for p in tmp_path.iterdir()] == ["r"]


@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        (["deploy", "{cfg}", "check", "--dir", "{out}"], "--dir"),
        (["virtual-cell", "{cfg}", "--out", "{out}"], "--out"),
    ],
)
def test_deploy_and_virtual_cell_never_write_into_a_users_folder(tmp_path, cli, argv, flag):
    """A deployment directory or a virtual cell's --out holding a user's file (or a folder
    named like a stage) is refused before anything starts; nothing in it is touched."""
    cfg = ROOT / "sim_configs" / "virtual_panel.yaml"
    out = tmp_path / "mine"
    (out / "run").mkdir(parents=True)  # a user's own folder named like a deploy stage
    (out / "notes.txt").write_text("mine")
    res = cli(*[a.format(cfg=cfg, out=out) for a in argv])
    assert res.returncode == 2, res.stderr
    last = res.stderr.strip().splitlines()[-1]
    assert f"{flag} {out} holds files that are not a spray-stack" in last
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", "run"]
    assert (out / "notes.txt").read_text() == "mine"
