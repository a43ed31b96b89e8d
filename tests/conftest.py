"""Shared fixtures: an in-process CLI runner (no interpreter start and Drake import per call)
and session-scoped planned cells, so the suite plans each demo cell once."""

from __future__ import annotations

import contextlib
import io
import os
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class CliResult:
    """What ``subprocess.run(..., capture_output=True, text=True)`` would have returned."""

    args: list[str]
    returncode: int
    stdout: str
    stderr: str


def run_in_process(*argv: str, cwd: Path | str | None = None) -> CliResult:
    """``spraystack ARGV`` in this interpreter: same exit code, stdout and stderr as the
    console script (signals and real-time behaviour still need a subprocess)."""
    from stack.cli import main

    out, err = io.StringIO(), io.StringIO()
    here = os.getcwd()
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(list(argv))
            except SystemExit as exc:  # argparse: --help, usage errors
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    finally:
        os.chdir(here)
    return CliResult(list(argv), int(code), out.getvalue(), err.getvalue())


@pytest.fixture(scope="session")
def cli():
    return run_in_process


@pytest.fixture(scope="session")
def planned_plate(tmp_path_factory) -> Path:
    """``spraystack plan sim_configs/plate.yaml`` once per session: the plan directory."""
    out = tmp_path_factory.mktemp("planned") / "plate"
    res = run_in_process("plan", str(ROOT / "sim_configs" / "plate.yaml"), "--out", str(out))
    assert res.returncode == 0, res.stderr
    return out
