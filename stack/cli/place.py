"""`spraystack place CELL.yaml`: find a base pose that reaches the part; write a ready cell."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from stack.errors import Exit


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", type=Path, help="cell YAML (robot.place sets mounts and bounds)")
    p.add_argument("--out", type=Path, default=Path("out/place"), help="output directory")
    p.add_argument(
        "--mounts",
        help="comma-separated mounts to try: floor, wall, ceiling (default: robot.place.mounts)",
    )
    p.add_argument("--json", action="store_true", help="print place.json to stdout")


def run(args: argparse.Namespace) -> int:
    from stack.cli.plan import load_cell
    from stack.jobs.outdir import check_output_directory, staged_output
    from stack.jobs.place import place_robot, write_place_outputs
    from stack.motion.options import PlaceOptions
    from stack.scenario import parse_section

    cfg = load_cell(args.config)
    if args.mounts:
        mounts = [m.strip() for m in args.mounts.split(",") if m.strip()]
        place = parse_section(
            PlaceOptions, {**cfg.robot.place.model_dump(mode="json"), "mounts": mounts}, "--mounts"
        )
        cfg = cfg.model_copy(update={"robot": cfg.robot.model_copy(update={"place": place})})
    check_output_directory(args.out, "place")
    placement = place_robot(cfg, progress=not args.json)
    result = placement.search
    with staged_output(args.out, "place") as tmp:
        report = write_place_outputs(placement, args.config, tmp)
    if args.json:
        print(json.dumps(report))
    else:
        s = result.seconds
        print(
            f"robot reach   {result.reach_m:.2f} m from the base with the gun aimed as the part "
            f"needs ({result.longest_reach_m:.2f} m stretched out)"
        )
        print(
            f"screened      {result.screened} base poses (coarse {s['coarse']:.1f} s, medium "
            f"{s['medium']:.1f} s, dense {s['dense']:.1f} s, planned {s['full_check']:.1f} s)"
        )
        for c in result.ranked[:3]:
            plan = ""
            if c.plan is not None:
                plan = (
                    f", plan accepts it (cycle {c.plan.cycle_time_s:.1f} s)"
                    if c.plan.accepted
                    else ", plan refuses it"
                )
            slow = (
                f", {c.plan.slowed_strokes} strokes slowed"
                if c.accepted and c.plan.slowed_strokes
                else ""
            )
            own = " (the cell's own)" if c.pose.given else ""
            print(
                f"candidate     {c.pose.mount:8s} xyz {c.pose.as_dict()['xyz']} yaw "
                f"{c.pose.yaw_deg:7.1f}°{own}: sampled {100 * c.fraction:.1f} %{plan}{slow}"
            )
        print(f"seconds       {sum(s.values()):.1f}")
        print(f"wrote         {args.out}/ (cell.yaml, place.json, reachability.png)")
    if not result.found:
        print(f"spraystack place: {result.message}", file=sys.stderr)
        return int(Exit.NOT_FOUND)
    if not args.json:
        print(f"spraystack place: {result.message}; plan it: spraystack plan {args.out}/cell.yaml")
    return 0
