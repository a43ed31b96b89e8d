"""`spraystack` console script: one subcommand per pipeline stage.

Each stage module that offers a subcommand exposes ``add_arguments(parser)``
and ``run(args) -> int``; they are imported lazily so ``spraystack --help``
stays fast and a broken optional stage cannot take the others down. Every command
exits with a code of :class:`stack.errors.Exit` (README, "Exit codes").
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.util
import sys
import warnings

from stack.errors import Exit, Note, SprayStackError

#: subcommand name -> (module path, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "deposition": (
        "stack.cli.deposition",
        "deposition model and optimal stroke overlap / gun speed (reference §1)",
    ),
    "paths": ("stack.cli.paths", "workpiece -> patches -> strokes and gun poses -> coating"),
    "order": (
        "stack.cli.order",
        "order trajectories into the shortest tour (TTOI, reference §2-3)",
    ),
    "place": ("stack.cli.place", "search a robot base pose that reaches the part"),
    "plan": ("stack.cli.plan", "whole chain to a timed joint trajectory (IK + TOPP-RA)"),
    "batch": ("stack.cli.batch", "plan a part catalogue on Dask (local cluster or scheduler)"),
    "run": ("stack.cli.run", "execute a trajectory on the simulated cell"),
    "deploy": ("stack.cli.deploy", "check, rehearse, commission and run a real cell (stages)"),
    "virtual-cell": ("stack.cli.virtual_cell", "the cell's drives, PLC and arm in a process"),
}


def _stage_available(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


def build_parser(argv: list[str]) -> tuple[argparse.ArgumentParser, object | None]:
    """Parser with every available subcommand; only the one named in ``argv`` is imported."""
    parser = argparse.ArgumentParser(
        prog="spraystack",
        description="Robotic spray painting of complex curved surfaces.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    chosen = None
    for name, (module_path, help_text) in SUBCOMMANDS.items():
        if not _stage_available(module_path):
            continue
        p = sub.add_parser(name, help=help_text, description=help_text)
        if argv and argv[0] == name:
            chosen = importlib.import_module(module_path)
            chosen.add_arguments(p)
    return parser, chosen


@contextlib.contextmanager
def notes_printed(command: str):
    """Each :class:`stack.errors.Note` a stage raises, once, as ``spraystack CMD: note: ...``
    on stderr; other warnings as Python shows them."""
    seen: set[str] = set()
    with warnings.catch_warnings():
        warnings.simplefilter("always", Note)
        shown = warnings.showwarning

        def show(message, category, filename, lineno, file=None, line=None):
            if not issubclass(category, Note):
                return shown(message, category, filename, lineno, file, line)
            if str(message) not in seen:
                seen.add(str(message))
                print(f"spraystack {command}: note: {message}", file=sys.stderr)

        warnings.showwarning = show
        yield


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser, module = build_parser(argv)
    args = parser.parse_args(argv)
    try:
        with notes_printed(args.command):
            return int(module.run(args) or 0)
    except SprayStackError as exc:
        print(f"spraystack {args.command}: error: {exc}", file=sys.stderr)
        return int(exc.exit_code)
    except KeyboardInterrupt:
        print(f"spraystack {args.command}: interrupted", file=sys.stderr)
        return int(Exit.CANCELLED)


if __name__ == "__main__":
    sys.exit(main())
