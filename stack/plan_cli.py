"""`spraystack plan CONFIG.yaml --out DIR`: a cell config to a timed joint trajectory."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import sim_configs
from stack.config import CellConfig, load_yaml, parse_config

DEMO_CELL = Path(sim_configs.__file__).resolve().parent / "hood.yaml"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", type=Path, nargs="?", help=f"cell YAML (default {DEMO_CELL.name})")
    p.add_argument("--out", type=Path, default=Path("out/plan"), help="output directory")
    p.add_argument("--json", action="store_true", help="print report.json to stdout")


def load_cell(path: Path | None) -> tuple[CellConfig, Path]:
    path = path or DEMO_CELL
    cfg = parse_config(load_yaml(path), CellConfig, str(path))
    return cfg, path.resolve().parent


def run(args: argparse.Namespace) -> int:
    from stack.pipeline import staged_directory
    from stack.planning import plan_cell, write_plan_outputs

    cfg, base = load_cell(args.config)
    result = plan_cell(cfg, base, progress=not args.json)
    with staged_directory(args.out) as tmp:
        report = write_plan_outputs(result, tmp)
    if args.json:
        print(json.dumps(report))
        return 0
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
    for issue in report["timing"].get("speed_issues", [])[:5]:
        print(f"speed issue   {issue.get('message', issue)}")
    print(
        "seconds       "
        + ", ".join(f"{k} {v:.2f}" for k, v in report["seconds"].items() if "." not in k)
    )
    print(f"wrote         {args.out}/")
    return 0
