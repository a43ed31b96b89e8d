"""Shared fixtures: an in-process CLI runner (no interpreter start and Drake import per call)
and session-scoped planned cells, so the suite plans each demo cell once; and the off-host
guard (tests/netguard/netguard.py) for this process and every Python process the tests
start, which fails the test during which anything reached beyond 127.0.0.0/8 and ::1."""

from __future__ import annotations

import contextlib
import io
import json
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NETGUARD = ROOT / "tests" / "netguard"

sys.path.insert(0, str(NETGUARD))
import netguard  # noqa: E402

if not os.environ.get(netguard.LOG_ENV):
    _log_dir = tempfile.mkdtemp(prefix="spraystack-netguard-")
    os.environ[netguard.LOG_ENV] = os.path.join(_log_dir, "refused.jsonl")
if os.environ.get("PYTEST_XDIST_WORKER"):  # a worker of `pytest -n N`: a log of its own, so
    # a refusal fails the test of the worker (or of its child) that made it, and no other
    os.environ[netguard.LOG_ENV] += "." + os.environ["PYTEST_XDIST_WORKER"]
os.environ["PYTHONPATH"] = os.pathsep.join(
    [str(NETGUARD), *filter(None, [os.environ.get("PYTHONPATH")])]
)  # child processes: sitecustomize.py installs the guard
netguard.install()


class _Refusals:
    """The guard's log, read from where the last look stopped."""

    def __init__(self, path: Path):
        self.path, self.offset = path, path.stat().st_size if path.exists() else 0

    def new(self) -> list[dict]:
        try:
            with open(self.path, "rb") as fh:
                fh.seek(self.offset)
                data = fh.read()
        except FileNotFoundError:
            return []
        whole = data[: data.rfind(b"\n") + 1]
        self.offset += len(whole)
        return [json.loads(line) for line in whole.splitlines()]


_refusals = _Refusals(Path(os.environ[netguard.LOG_ENV]))


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    """A test phase (setup, the test, teardown) during which the guard refused anything, in
    this process or a child, fails with the first refusal: what, where, by which process."""
    report = yield
    new = _refusals.new()
    if new:
        r = new[0]
        more = f" (and {len(new) - 1} more)" if len(new) > 1 else ""
        report.outcome = "failed"
        report.longrepr = (
            f"off-host traffic during {call.when}: {r['event']} {r['address']} by pid "
            f"{r['pid']} ({r['argv']}) at {r['where']}{more}"
        )
    return report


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
def planned_plate_json(tmp_path_factory) -> tuple[Path, dict]:
    """``spraystack plan sim_configs/plate.yaml --json`` once per session: the plan
    directory and the report printed on stdout (tests only read them)."""
    out = tmp_path_factory.mktemp("planned") / "plate"
    res = run_in_process(
        "plan", str(ROOT / "sim_configs" / "plate.yaml"), "--out", str(out), "--json"
    )
    assert res.returncode == 0, res.stderr
    return out, json.loads(res.stdout)


@pytest.fixture(scope="session")
def planned_plate(planned_plate_json) -> Path:
    """The plan directory of the demo plate cell, planned once per session."""
    return planned_plate_json[0]


@pytest.fixture(scope="session")
def paths_plate(tmp_path_factory) -> tuple[Path, dict]:
    """``spraystack paths demo:plate --json`` once per session: the output directory (alone
    in its folder) and the summary printed on stdout. Tests that change it copy it first."""
    out = tmp_path_factory.mktemp("paths") / "plate"
    res = run_in_process("paths", "demo:plate", "--out", str(out), "--json")
    assert res.returncode == 0, res.stderr
    return out, json.loads(res.stdout)
