"""Output directories of `spraystack paths | plan | run | place | virtual-cell` (``--out``)
and of `spraystack deploy` (``--dir``).

One rule for every command: ``--out`` must be new, empty, or an earlier output of the *same*
command, and nothing else is ever moved or deleted. An earlier output is recognised by its
files: one of the command's signature files is there and every entry is a name the command
writes (a user's own file inside makes it "not an output", so it is refused, not replaced).
The check runs before any work, and it probes that the directory can really be written (a
read-only folder or file system is refused in one line, not after a full plan).

Two ways to write: :func:`staged_output` writes into a hidden sibling and swaps it in when
complete (paths, plan, place); :class:`RunDirectory` writes in place as it goes, so a crash
keeps the log (run), and puts an earlier run back if this one is refused before it moves.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

from stack.errors import ConfigError

#: command -> (signature files: one of them marks an earlier output, every name it writes)
OUTPUTS: dict[str, tuple[tuple[str, ...], frozenset[str]]] = {
    "paths": (
        ("summary.json", "strokes.json"),
        frozenset(
            {
                "strokes.npz",
                "strokes.json",
                "summary.json",
                "coating.json",
                "patches.png",
                "thickness_map.png",
                "thickness_hist.png",
            }
        ),
    ),
    "plan": (
        ("report.json", "trajectory.npz"),
        frozenset(
            {
                "trajectory.npz",
                "trajectory.csv",
                "report.json",
                "thickness_map.png",
                "joints.png",
                "tcp_speed.png",
                "ttoi_convergence.png",
                "film_points.npz",
                "drake_parser.log",
            }
        ),
    ),
    "run": (
        ("run.json", "execution_log.csv", "events.jsonl"),
        frozenset(
            {
                "run.json",
                "execution_log.csv",
                "events.jsonl",
                "replay.html",
                "thickness_simulated.png",
                "following_error.png",
                "drake_parser.log",
                "plan",
            }
        ),
    ),
    "place": (
        ("place.json",),
        frozenset({"place.json", "cell.yaml", "reachability.png", "drake_parser.log"}),
    ),
}
OUTPUTS["virtual-cell"] = (
    # virtual_cell.stdout: `deploy dry-run` starts the cell with its output captured there
    ("virtual_cell.json", "virtual_cell.log", "virtual_cell.stdout"),
    frozenset(
        {
            "virtual_cell.stdout",
            "virtual_cell.log",
            "virtual_cell.json",
            "virtual_cell_events.json",
            "film.npz",
            "replay.html",
        }
    ),
)
#: a deployment directory gathers its stages over days: manifest, plan, one folder per stage
#: (an earlier one of the same stage kept as ``<stage>.<n>``)
DEPLOY_STAGES = ("check", "dry-run", "commission", "run", "serve")
OUTPUTS["deploy"] = (
    ("manifest.json", "plan"),  # a check that stopped after planning left only the plan
    frozenset({"manifest.json", "plan", *DEPLOY_STAGES}),
)
#: `spraystack batch`: the summary beside one plan output per part (stack.jobs.batch)
OUTPUTS["batch"] = (("summary.json",), frozenset({"summary.json", "summary.csv", "index.html"}))
#: inside a run's output, these folders are outputs of another command
_NESTED = {("run", "plan"): "plan", ("deploy", "plan"): "plan"}
#: folders a command writes itself, whatever they hold, under their name or ``<name>.<n>``
_OWN_FOLDERS = {"deploy": frozenset(DEPLOY_STAGES), "batch": frozenset({"thumbnails"})}
#: a command whose other folders, whatever their names, are outputs of another (or empty)
_PART_FOLDERS = {"batch": "plan"}
#: what staged_output leaves while it writes (a part folder of a batch being replaced)
_STAGING = (".part", ".partial", ".old")


def _own_folder(command: str, name: str) -> bool:
    base, _, n = name.rpartition(".")
    own = _OWN_FOLDERS.get(command, frozenset())
    return name in own or (base in own and n.isdigit())


def _is_output_of(path: Path, command: str) -> bool:
    signature, names = OUTPUTS[command]
    entries = list(path.iterdir())
    if not any((path / s).exists() for s in signature):
        return False
    for p in entries:
        if p.name.startswith(".") and p.name.endswith(_STAGING):  # our temp files and folders
            continue
        if p.is_dir() and _own_folder(command, p.name):
            continue
        part = _PART_FOLDERS.get(command)
        if part is not None and p.is_dir() and p.name not in names:
            if any(p.iterdir()) and not _is_output_of(p, part):
                return False
            continue
        if p.name not in names:
            return False
        nested = _NESTED.get((command, p.name))
        if nested is not None and p.is_dir() and any(p.iterdir()):
            if not _is_output_of(p, nested):
                return False
        elif nested is None and p.is_dir():
            return False
    return True


def _probe_writable(folder: Path, out: Path, flag: str = "--out") -> None:
    """Create and remove a scratch directory in ``folder``: the only test that also catches
    read-only file systems and root on a sysfs (``os.access`` says yes to both)."""
    try:
        Path(tempfile.mkdtemp(prefix=".spraystack-probe.", dir=folder)).rmdir()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise ConfigError(f"{flag} {out}: cannot write in {folder} ({reason})") from None


def check_output_directory(out: str | Path, command: str, flag: str = "--out") -> Path:
    """``out`` resolved, after refusing (one line) anything but a new or empty directory or
    an earlier output of ``command``, and anything that cannot be written."""
    if command not in OUTPUTS:
        raise ValueError(f"unknown command {command!r}")
    out = Path(out).expanduser().resolve()
    cwd = Path.cwd().resolve()
    if out == cwd or out.parent == out or out in cwd.parents:
        raise ConfigError(
            f"{flag} {out}: name a directory for the {command} output, not this one or / "
            "(or a folder holding this one)"
        )
    if out.exists() or out.is_symlink():
        if not out.is_dir():
            raise ConfigError(f"{flag} {out} exists and is not a directory; choose another name")
        entries = sorted(p.name for p in out.iterdir())
        if entries and not _is_output_of(out, command):
            names = OUTPUTS[command][1]
            foreign = [e for e in entries if e not in names] or entries
            entries = foreign + [e for e in entries if e not in foreign]
            others = [c for c in OUTPUTS if c != command and _is_output_of(out, c)]
            what = f" (it is a {others[0]} output)" if others else ""
            raise ConfigError(
                f"{flag} {out} holds files that are not a spray-stack {command} "
                f"({', '.join(entries[:3])}...){what}; choose another directory"
            )
        _probe_writable(out, out, flag)
        _probe_writable(out.parent, out, flag)
        return out
    ancestor = out.parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ConfigError(f"{flag} {out}: {ancestor} is a file, not a directory")
    _probe_writable(ancestor, out, flag)
    return out


def _move_aside(out: Path, suffix: str) -> Path:
    """Rename ``out`` to a new hidden sibling (a unique name: never one the user has)."""
    aside = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=suffix, dir=out.parent))
    os.replace(out, aside)  # a directory may replace an empty directory
    return aside


@contextmanager
def staged_output(out: str | Path, command: str):
    """Yield a hidden sibling directory to write into; when the block ends without an
    error it replaces ``out`` (checked by :func:`check_output_directory`), else it goes."""
    out = check_output_directory(out, command)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    try:
        yield tmp
        out = check_output_directory(out, command)  # still ours after the work?
        if out.exists():
            old = _move_aside(out, ".old")
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


class RunDirectory:
    """Where a run writes as it goes (a crash keeps what was written, so it is not staged).
    An earlier run in it is moved aside to a hidden sibling and deleted when this run ends;
    if this run never started moving (refused, failed before), the earlier one is put back.
    Set ``executed`` once the executor has started."""

    def __init__(self, out: str | Path, command: str = "run"):
        self.command = command
        self.out = check_output_directory(out, command)
        self.previous: Path | None = None
        self.executed = False

    def __enter__(self) -> RunDirectory:
        out = check_output_directory(self.out, self.command)
        if out.exists():
            self.previous = _move_aside(out, ".previous")
        out.mkdir(parents=True)
        return self

    def __exit__(self, kind, exc, tb) -> None:
        if kind is not None and not self.executed:
            shutil.rmtree(self.out, ignore_errors=True)
            if self.previous is not None:
                os.replace(self.previous, self.out)
        elif self.previous is not None:
            shutil.rmtree(self.previous, ignore_errors=True)
