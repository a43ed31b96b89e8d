"""IK throughput on a hood-sized raster in a well-placed paint6 cell.

    .venv/bin/python benchmarks/bench_ik.py [--robot paint6] [--stride 1] [--no-collision] [--json]
    .venv/bin/python benchmarks/bench_ik.py --robot orbit6 --center 0.6 0 0.1 --size 0.5 0.8

The program: a 1.4 m x 1.1 m crowned panel (3 m crown radius) at 100 mm standoff, strokes
along the 1.4 m side with 10 mm pose step and 70 mm spacing, 60 mm lead-in/out and 5-pose
air moves; the panel mesh is the collision workpiece (convex tiles). Targets: >= 800 poses/s
and >= 99 % solved. ``--snopt``: every pose by SNOPT (no Gauss-Newton continuation), as
before issue 22.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # synthetic cases

import argparse
import json
import time

from synthetic import synthetic_panel_mesh, synthetic_raster_path

from stack.motion.kinematics import (
    IKOptions,
    solve_gun_path,
)
from stack.motion.robot import build_robot_model, builtin_robot_yaml


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="paint6")
    ap.add_argument("--stride", type=int, default=1, help="collision check stride")
    ap.add_argument("--no-collision", action="store_true")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument(
        "--center",
        type=float,
        nargs=3,
        default=(0.95, 0.0, 0.6),
        help="panel centre in the robot base frame, m",
    )
    ap.add_argument(
        "--size",
        type=float,
        nargs=2,
        default=(1.1, 1.4),
        help="panel size (stroke step direction, stroke direction), m",
    )
    ap.add_argument("--snopt", action="store_true", help="no Gauss-Newton continuation")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    t0 = time.perf_counter()
    mesh = synthetic_panel_mesh(center=args.center, size=args.size)
    model = build_robot_model(
        builtin_robot_yaml(args.robot), workpiece=None if args.no_collision else mesh
    )
    build_s = time.perf_counter() - t0
    path = synthetic_raster_path(center=args.center, size=args.size)
    opt = IKOptions(
        min_distance_m=None if args.no_collision else 0.02,
        collision_check_stride=args.stride,
        newton_continuation=not args.snopt,
    )
    runs, cpu = [], []
    jp = None
    for _ in range(args.repeat):
        t, c = time.perf_counter(), time.process_time()
        jp = solve_gun_path(model, path, opt)
        runs.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    best = min(runs)
    n = len(path.points)
    out = {
        "robot": args.robot,
        "poses": n,
        "strokes": len(path.strokes),
        "collision": not args.no_collision,
        "collision_pieces": model.workpiece_geometry,
        "collision_check_stride": args.stride,
        "model_build_s": round(build_s, 3),
        "solve_s": [round(r, 3) for r in runs],
        "solve_cpu_s": [round(r, 3) for r in cpu],
        "snopt_calls": jp.report.solver_calls,
        "poses_per_s": round(n / best, 1),
        "poses_per_s_median": round(n / sorted(runs)[len(runs) // 2], 1),
        "success_fraction": jp.report.success_fraction,
        "min_clearance_m": jp.report.min_clearance_m,
        "issues": jp.report.counts(),
    }
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        for k, v in out.items():
            print(f"{k:>24}: {v}")
        ok = out["poses_per_s"] >= 800 and out["success_fraction"] >= 0.99
        print(f"{'target (>=800/s, >=99%)':>24}: {'met' if ok else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
