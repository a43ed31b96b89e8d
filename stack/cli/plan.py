"""`spraystack plan CONFIG.yaml --out DIR`: a cell config to a timed joint trajectory."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from stack.cli.common import add_min_in_tolerance, interrupt_is_interrupt
from stack.errors import PlanningError
from stack.io import shipped_dir
from stack.jobs.limits import MIN_IN_TOLERANCE_PERCENT
from stack.jobs.plan import plan_warnings
from stack.scenario import Scenario, load_scenario

__all__ = ["MIN_IN_TOLERANCE_PERCENT", "load_cell", "plan_warnings", "run"]

DEMO_CELL = shipped_dir("sim_configs") / "hood.yaml"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", type=Path, nargs="?", help=f"cell YAML (default {DEMO_CELL.name})")
    p.add_argument("--out", type=Path, default=Path("out/plan"), help="output directory")
    p.add_argument("--json", action="store_true", help="print report.json to stdout")
    add_min_in_tolerance(
        p,
        "warn when less of the predicted film (timed path) is within paint.target_um ± "
        f"paint.tolerance_um (default {MIN_IN_TOLERANCE_PERCENT:g})",
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help="make those warnings an error: exit 2 and write nothing",
    )


def load_cell(path: Path | None) -> Scenario:
    """The cell file (default: the demo hood) as a scenario."""
    return load_scenario(path or DEMO_CELL)


def run(args: argparse.Namespace) -> int:
    with interrupt_is_interrupt():
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    from stack.jobs.outdir import check_output_directory, staged_output
    from stack.jobs.plan import plan_cell, write_plan_outputs
    from stack.motion.plant import PARSER_LOG, parser_summary

    cfg = load_cell(args.config)
    check_output_directory(args.out, "plan")  # before the plan: a bad --out costs no plan
    result = plan_cell(cfg, progress=not args.json)
    warnings = plan_warnings(result.report(), cfg, args.min_in_tolerance)
    if args.strict and warnings:
        more = f" (and {len(warnings) - 1} more)" if len(warnings) > 1 else ""
        raise PlanningError(f"{warnings[0]}{more}; --strict: nothing written to {args.out}")
    with staged_output(args.out, "plan") as tmp:
        report = write_plan_outputs(result, tmp, warnings)
    if args.json:
        print(json.dumps(report))
    else:
        print_summary(report, args.out)
    note = parser_summary(result.robot.parser_warnings, args.out / PARSER_LOG)
    if note:
        print(f"spraystack plan: note: {note}", file=sys.stderr)
    for w in warnings:  # last, so they are what the user sees
        print(f"spraystack plan: WARNING: {w}", file=sys.stderr)
    return 0


def print_summary(report: dict, out: Path) -> None:
    t = report["thickness_um"]
    print(f"cell          {report['cell']['name']}  robot {report['robot']['name']}")
    print(
        f"program       {report['patches']} patches, {report['strokes']} strokes, "
        f"{report['poses']} poses, IK {100 * report['ik_success_fraction']:.2f} % solved"
    )
    print(
        f"cycle time    {report['cycle_time_s']:.1f} s (spray {report['spray_time_s']:.1f} s); "
        f"path {report['path_length_m']['spray']:.1f} m spray + "
        f"{report['path_length_m']['transition']:.1f} m air"
    )
    print(
        f"tool speed    {100 * report['tool_speed_within_2pct_fraction']:.1f} % of painted "
        f"samples within ±2 % of {report['speed_mm_s']:.1f} mm/s; "
        f"joint limits {'OK' if report['joint_limits_ok'] else 'VIOLATED'}"
    )
    print(
        f"film          {t['samples']} points: mean {t['mean']:.1f}  min {t['min']:.1f}  "
        f"max {t['max']:.1f} µm, {100 * t['within_tolerance_fraction']:.1f} % in tolerance"
    )
    c = report["swept_clearance"]
    if c is not None:
        near = (
            f"min {1e3 * c['min_clearance_m']:.1f} mm ({' – '.join(c['pair'])}) "
            f"at t = {c['time_s']:.2f} s"
            if c["min_clearance_m"] is not None
            else f"nothing within {1e3 * c['max_distance_m']:.0f} mm"
        )
        print(f"clearance     {near}, {c['checked_configurations']} configurations checked")
    issues = report["timing"].get("speed_issues", [])
    for issue in issues[:5]:
        print(f"speed issue   {issue['message']}")
    if len(issues) > 5:
        print(f"speed issue   ... and {len(issues) - 5} more (report.json timing.speed_issues)")
    print(
        "seconds       "
        + ", ".join(f"{k} {v:.2f}" for k, v in report["seconds"].items() if "." not in k)
    )
    print(f"wrote         {out}/", flush=True)
