"""Project set-up that must always hold: README commands, CI script, lint."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    block = text.split("```sh\n", 1)[1].split("```", 1)[0]
    return [line for line in block.splitlines() if line.strip()]


def test_readme_starts_with_exactly_two_commands():
    text = (ROOT / "README.md").read_text()
    assert text.split("\n\n", 1)[1].startswith("```sh\n"), "commands must come first"
    assert len(readme_commands()) == 2


def test_ci_runs_the_readme_commands_verbatim():
    """Each README command is a line of .ci/run as it is, or the command a line runs in the
    tests' loopback-only network namespace (``unshare -n sh -c '... && exec COMMAND'``)."""
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    for command in readme_commands():
        in_namespace = [
            line for line in ci
            if line.startswith("unshare -n ") and line.endswith(f"&& exec {command}'")
        ]  # fmt: skip
        assert command in ci or in_namespace, command


def test_ruff_clean():
    out = subprocess.run(
        [sys.executable, "-m", "ruff", "check", "--no-cache", "."],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stdout + out.stderr


def test_robots_and_demo_cells_ship_in_the_wheel():
    """A non-editable install must find robots/ and sim_configs/: every file is package data."""
    import fnmatch
    import tomllib

    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert {"robots*", "sim_configs"} <= set(setuptools["packages"]["find"]["include"])
    patterns = setuptools["package-data"]["*"]
    for folder in ("robots", "sim_configs"):
        files = [
            p
            for p in (ROOT / folder).rglob("*")
            if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".py"
        ]
        assert files, folder
        for p in files:
            assert any(fnmatch.fnmatch(p.name, pat) for pat in patterns), p
    for folder in (ROOT / "robots").iterdir():
        if folder.is_dir() and folder.name != "__pycache__":
            assert (folder / "robot.yaml").is_file(), folder
