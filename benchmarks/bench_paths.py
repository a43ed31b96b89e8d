"""Patch + raster + coating on the demo parts: time per stage, film at 200 gauge points,
and coating throughput in point-samples per second.

Run: .venv/bin/python benchmarks/bench_paths.py [--parts hood compound plate] [--json]
     .venv/bin/python benchmarks/bench_paths.py --plan sim_configs/hood.yaml   (through IK + timing)
Targets (issue 3): demo:hood ≥ 98 % of 200 points in 50 ± 10 µm; hood chain < 10 s.
Issue 14 (--plan, the timed trajectory): hood ≥ 99.9 % of the painted area in tolerance, axis
tilt < 0.2° on painted samples, film std ≤ 1.5 µm.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from stack.jobs.paths import plan_paths
from stack.scenario import PathsScenario
from stack.surface.coating import predict_thickness
from stack.surface.raster import program_from_strokes


def bench(part: str) -> dict:
    t0 = time.perf_counter()
    result = plan_paths(PathsScenario(), part=f"demo:{part}")
    wall = time.perf_counter() - t0
    # Coating throughput: (surface points) × (densified gun samples that paint them).
    wp, patches = result.workpiece, result.patches
    ids = np.unique(wp.mesh.faces[patches.face_patch >= 0])
    program = program_from_strokes(result.strokes)
    guns = program.sub_samples()[0]
    t1 = time.perf_counter()
    predict_thickness(result.model, program, wp.mesh.vertices[ids], wp.vertex_normals[ids], wp.mesh)
    coat = time.perf_counter() - t1
    s = result.coating.samples
    return {
        "part": part,
        "patches": len(patches),
        "strokes": len(result.strokes),
        "poses": result.poses,
        "wall_s": round(wall, 3),
        "stage_s": {k: round(v, 3) for k, v in result.seconds.items()},
        "within_tolerance_200": s.within_tolerance_fraction,
        "film_200_um": {"mean": s.mean, "min": s.min, "max": s.max, "std": s.std},
        "area": result.coating.area.to_json(),
        "transfer_efficiency": result.coating.transfer_efficiency,
        "coating_points": int(len(ids)),
        "coating_gun_samples": int(len(guns)),
        "coating_s": round(coat, 3),
        "point_samples_per_s": len(ids) * len(guns) / coat,
    }


def bench_plan(cell: str) -> dict:
    """`spraystack plan` on a cell: film over the painted area and axis tilt while painting."""
    from pathlib import Path

    from stack.cli.plan import load_cell
    from stack.jobs.plan import plan_cell

    cfg = load_cell(Path(cell))
    t0 = time.perf_counter()
    result = plan_cell(cfg)
    wall = time.perf_counter() - t0
    tilt = np.degrees(result.joint_path.angle_error_rad)[result.gun_path.valve_on]
    report = result.report()
    return {
        "cell": cell,
        "wall_s": round(wall, 2),
        "ik_s": round(result.seconds.get("ik", float("nan")), 2),
        "within_tolerance_200": report["thickness_um"]["within_tolerance_fraction"],
        "area": report["coating"]["area"],
        "transfer_efficiency": report["coating"]["transfer_efficiency"],
        "tilt_painted_deg": {"mean": float(tilt.mean()), "max": float(tilt.max())},
        "tool_speed_within_2pct_fraction": report["tool_speed_within_2pct_fraction"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--parts", nargs="+", default=["hood", "compound", "plate"])
    parser.add_argument("--plan", metavar="CELL.yaml", help="run plan on this cell instead")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.plan:
        print(json.dumps(bench_plan(args.plan), indent=None if not args.json else 2))
        return
    rows = [bench(p) for p in args.parts]
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    for r in rows:
        f = r["film_200_um"]
        print(
            f"demo:{r['part']:<9} {r['patches']} patches {r['strokes']:3d} strokes "
            f"{r['poses']:5d} poses | chain {r['wall_s']:.2f} s {r['stage_s']} | "
            f"200 pts: {100 * r['within_tolerance_200']:.1f} % in tol, mean {f['mean']:.1f} "
            f"min {f['min']:.1f} max {f['max']:.1f} µm | area "
            f"{100 * r['area']['in_tolerance_area_fraction']:.2f} % in tol, std "
            f"{r['area']['std_um']:.2f}, min {r['area']['min_um']:.1f} at {r['area']['min_at_m']}, "
            f"TE {100 * r['transfer_efficiency']:.0f} % | coating {r['coating_points']} pts × "
            f"{r['coating_gun_samples']} gun samples in {r['coating_s']:.2f} s = "
            f"{r['point_samples_per_s'] / 1e6:.0f} M point-samples/s"
        )


if __name__ == "__main__":
    main()
