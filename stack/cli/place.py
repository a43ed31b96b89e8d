"""`spraystack place CELL.yaml`: find a base pose that reaches the part; write a ready cell."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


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
    result = place_robot(cfg, progress=not args.json)
    with staged_output(args.out, "place") as tmp:
        report = write_place_outputs(result, args.config, tmp)
    if args.json:
        print(json.dumps(report))
    else:
        s = result.seconds
        print(f"robot reach   {result.reach_m:.2f} m from the base")
        print(
            f"screened      {result.screened} base poses (coarse {s['coarse']:.1f} s, medium "
            f"{s['medium']:.1f} s, dense {s['dense']:.1f} s, full check {s['full_check']:.1f} s)"
        )
        for c in result.ranked[:3]:
            full = "" if c.full_fraction is None else f", full check {100 * c.full_fraction:.2f} %"
            slow = f", {c.slowed_strokes} strokes slowed" if c.slowed_strokes else ""
            print(
                f"candidate     {c.pose.mount:8s} xyz {c.pose.as_dict()['xyz']} yaw "
                f"{c.pose.yaw_deg:7.1f}°: sampled {100 * c.fraction:.1f} %{full}{slow}"
            )
        print(f"seconds       {sum(s.values()):.1f}")
        print(f"wrote         {args.out}/ (cell.yaml, place.json, reachability.png)")
    if not result.found:
        print(f"spraystack place: {result.message}", file=sys.stderr)
        return 1
    if not args.json:
        print(f"spraystack place: {result.message}; plan it: spraystack plan {args.out}/cell.yaml")
    return 0
