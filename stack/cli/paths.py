"""`spraystack paths`: workpiece → patches → strokes and gun poses → predicted coating."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from stack.scenario import load_paths_scenario


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "part",
        nargs="?",
        help="mesh file (STL/OBJ/PLY/GLB/...) or demo:plate|hood|compound "
        "(default: workpiece.mesh of --config)",
    )
    p.add_argument("--units", choices=["mm", "m", "cm", "in"], help="units of the mesh file")
    p.add_argument(
        "--subdivide",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="refine a mesh too coarse for the spray radius (the default does so and says so); "
        "--no-subdivide refuses such a mesh instead",
    )
    p.add_argument("--config", type=Path, metavar="FILE.yaml", help="paint/raster options")
    p.add_argument("--out", type=Path, default=Path("out/paths"), help="output directory")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


def run(args: argparse.Namespace) -> int:
    from stack.jobs.outdir import check_output_directory, staged_output
    from stack.jobs.paths import plan_paths, write_paths_outputs

    check_output_directory(args.out, "paths")
    cfg = load_paths_scenario(args.config)
    if args.subdivide is not None:
        cfg = cfg.model_copy(
            update={"workpiece": cfg.workpiece.model_copy(update={"subdivide": args.subdivide})}
        )
    result = plan_paths(cfg, part=args.part, units=args.units, progress=not args.json)
    with staged_output(args.out, "paths") as tmp:
        write_paths_outputs(result, tmp)
    summary = result.summary()
    summary["out"] = str(args.out)
    if args.json:
        print(json.dumps(summary))
        return 0
    t = summary.get("thickness_um", {})
    print(f"part          {summary['part']}")
    print(f"units         {summary['units_line']}")
    print(f"spray sides   {summary['sides_line']}")
    print(f"patches       {summary['patches']}")
    print(f"strokes       {summary['strokes']}  ({summary['poses']} gun poses)")
    print(
        f"raster        spacing {summary['spacing_mm']:.1f} mm, speed "
        f"{summary['speed_mm_s']:.1f} mm/s, standoff {summary['standoff_mm']:.0f} mm"
    )
    print(f"spray length  {summary['spray_length_m']:.2f} m")
    if t:
        print(
            f"film at {t['samples']} points  mean {t['mean']:.1f}  min {t['min']:.1f}  "
            f"max {t['max']:.1f}  std {t['std']:.2f} µm; "
            f"{100 * t['within_tolerance_fraction']:.1f} % within tolerance"
        )
    for note in summary["notes"]:
        if not note.endswith(f"units {summary['units_line']}"):  # printed above
            print(f"note          {note}")
    print(f"wrote         {args.out}/")
    return 0
