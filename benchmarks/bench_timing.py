"""TOPP-RA timing + 4 ms verification of the hood-sized raster (see bench_ik.py).

.venv/bin/python benchmarks/bench_timing.py [--robot paint6] [--transitions rest_to_rest] [--json]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # synthetic cases

import argparse
import json
import time

from synthetic import synthetic_raster_path

from stack.motion.kinematics import IKOptions, solve_gun_path
from stack.motion.robot import build_robot_model, builtin_robot_yaml
from stack.motion.timing import TimingOptions, time_joint_path
from stack.motion.trajectory import from_timed, write_trajectory


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="paint6")
    ap.add_argument("--speed", type=float, default=0.2563, help="stroke speed m/s")
    ap.add_argument("--out", default=None, help="also write the trajectory artefact here")
    ap.add_argument("--transitions", default="blended", choices=("blended", "rest_to_rest"))
    ap.add_argument("--jerk-time", type=float, default=None, help="jerk_time_s (s)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    model = build_robot_model(builtin_robot_yaml(args.robot))
    path = synthetic_raster_path(speed_m_s=args.speed)
    jp = solve_gun_path(model, path, IKOptions(min_distance_m=None))
    t = time.perf_counter()
    extra = {} if args.jerk_time is None else {"jerk_time_s": args.jerk_time}
    opt = TimingOptions(allow_failed_poses=True, transitions=args.transitions, **extra)
    timed = time_joint_path(model, path, jp, opt)
    timing_s = time.perf_counter() - t
    write_s = None
    if args.out:
        t = time.perf_counter()
        write_trajectory(args.out, from_timed(timed, model.robot_id, {"name": "synthetic"}))
        write_s = round(time.perf_counter() - t, 3)
    r = timed.report
    out = {
        "robot": args.robot,
        "poses": len(path.points),
        "ik_success_fraction": jp.report.success_fraction,
        "timing_s": round(timing_s, 3),
        "write_s": write_s,
        "segments": len(timed.segments),
        "samples": r.samples,
        "cycle_time_s": round(r.cycle_time_s, 3),
        "spray_time_s": round(r.spray_time_s, 3),
        "path_length_m": {k: round(v, 3) for k, v in r.path_length_m.items()},
        "tool_speed_within_2pct_fraction": r.tool_speed_within_2pct_fraction,
        "joint_limits_ok": r.joint_limits_ok,
        "max_velocity_ratio": [round(x, 3) for x in r.max_velocity_ratio],
        "max_acceleration_ratio": [round(x, 3) for x in r.max_acceleration_ratio],
        "peak_torque_fraction": [round(x, 3) for x in r.peak_torque_fraction],
        "max_jerk_rad_s3": [round(x) for x in r.max_jerk_rad_s3],
        "transitions": {k: r.transitions[k] for k in ("mode", "total_s", "count")},
        "speed_issues": [i.message() for i in r.speed_issues],
        "warnings": list(r.warnings),
    }
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        for k, v in out.items():
            print(f"{k:>32}: {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
