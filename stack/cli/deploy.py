"""`spraystack deploy CELL.yaml STAGE`: check, dry-run, commission, run, serve (docs/deploy.md).

Exit codes (also the result code ``serve`` writes to the PLC): 0 ok, 1 safe stop after a
fault, 2 bad config / arguments, 3 cell not ready (refused before motion), 4 stopped by
SIGINT / SIGTERM, 5 stop not confirmed safe, 6 check failed, 7 dry-run disagrees with the plan.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

STAGES = ("check", "dry-run", "commission", "run", "serve")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", type=Path, help="cell YAML (hardware:, deploy:, virtual_cell:)")
    p.add_argument("stage", choices=STAGES)
    p.add_argument("--dir", type=Path, help="deployment directory (default: deploy.directory)")
    p.add_argument("--trajectory", type=Path, help="the program (default: <dir>/plan)")
    p.add_argument(
        "--virtual",
        action="store_true",
        help="talk to the virtual cell's transports (virtual_cell.replaces)",
    )
    p.add_argument("--yes", action="store_true", help="commission: confirm every step")
    p.add_argument("--cycles", type=int, help="serve: stop after this many cycles")
    p.add_argument(
        "--idle-timeout", type=float, help="serve: stop after this long without a cycle start (s)"
    )


def run(args: argparse.Namespace) -> int:
    from stack.cli.plan import load_cell
    from stack.jobs import deploy as d
    from stack.jobs.outdir import check_output_directory

    cfg = load_cell(args.config)
    dep = d.Deployment(args.config.resolve(), cfg, args.virtual, args.dir, args.trajectory)
    # new, empty or an earlier deployment directory: a user's files are never moved into
    # stage copies or written over
    check_output_directory(dep.directory, "deploy", "--dir")

    def say(text: str) -> None:
        print(text, flush=True)

    def confirm(text: str) -> bool:
        if args.yes:
            say(f"{text}: confirmed (--yes)")
            return True
        if not sys.stdin.isatty():
            say(f"{text}: no operator at a terminal; use --yes for automation")
            return False
        return input(f"{text}? [y/N] ").strip().lower() in ("y", "yes")

    try:
        if args.stage == "check":
            return d.stage_check(dep, say)
        if args.stage == "dry-run":
            return d.stage_dry_run(dep, say)
        if args.stage == "commission":
            return d.stage_commission(dep, confirm, say)
        if args.stage == "run":
            return d.stage_run(dep, say)
        return d.stage_serve(dep, say, args.cycles, args.idle_timeout)
    except d.StageFailed as exc:
        print(f"spraystack deploy {args.stage}: {exc}", file=sys.stderr)
        dep.record(
            args.stage,
            {"finished_utc": d.utc_now(), "ok": False, "exit_code": int(exc.code),
             "result": exc.code.name, "error": str(exc)},
        )  # fmt: skip
        return int(exc.code)
