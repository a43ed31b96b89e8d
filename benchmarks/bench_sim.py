"""Benchmark of the Drake-simulated cell: real-time factor and per-cycle cost.

A planned raster on a crowned panel (paint6, paper deposition model, film at every panel
vertex) is streamed by the executor as fast as the simulator steps (lock-step, no real-time
pacing); the trajectory is at least 30 s long. Reported: real-time factor (simulated time /
wall time) of the whole run, per-cycle wall cost of ``backend.cycle`` (mean, p50, p99) with
and without film accumulation, and with a Meshcat recording.

    .venv/bin/python benchmarks/bench_sim.py [--json]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # synthetic cases

import argparse
import gc
import json
import time

import numpy as np
from synthetic import synthetic_panel_mesh, synthetic_raster_path

from stack.deposition.models import ParabolicModel
from stack.hal.executor import Executor
from stack.motion.kinematics import (
    IKOptions,
    solve_gun_path,
)
from stack.motion.robot import build_robot_model, builtin_robot_yaml
from stack.motion.timing import time_joint_path
from stack.motion.trajectory import from_timed
from stack.sim import DrakeSimOptions, create_backend
from stack.surface.workpiece import workpiece_from_mesh

SIZE = (0.49, 0.9)  # 7 strokes of 0.9 m: > 30 s of trajectory


class TimedBackend:
    """Wraps ``backend.cycle`` to time every call."""

    def __init__(self, backend):
        self.backend = backend
        self.costs: list[float] = []
        inner = backend.cycle

        def timed(t_s, period_s):
            t = time.perf_counter()
            result = inner(t_s, period_s)
            self.costs.append(time.perf_counter() - t)
            return result

        backend.cycle = timed


def plan():
    robot = build_robot_model(builtin_robot_yaml("paint6"))
    gun = synthetic_raster_path(size=SIZE)
    jp = solve_gun_path(robot, gun, IKOptions(min_distance_m=None))
    tt = time_joint_path(robot, gun, jp)
    return from_timed(tt, robot.robot_id)


def run(traj, part, film: bool, meshcat: bool) -> dict:
    t_build = time.perf_counter()
    be = create_backend(
        builtin_robot_yaml("paint6"),
        workpiece=part,
        deposition_model=ParabolicModel.paper() if film else None,
        options=DrakeSimOptions(meshcat=meshcat),
        replay=meshcat,
        initial_q=traj.q[0],
    )
    build_s = time.perf_counter() - t_build
    timer = TimedBackend(be)
    summary = Executor(be, traj).run()
    film_um = be.film_um()
    costs = np.array(timer.costs) * 1e6
    out = {
        "film": film,
        "meshcat": meshcat,
        "completed": summary.completed,
        "simulated_s": be.simulated_time_s,
        "wall_s": summary.wall_s,
        "real_time_factor": be.simulated_time_s / summary.wall_s,
        "cycle_us_mean": float(costs.mean()),
        "cycle_us_p50": float(np.percentile(costs, 50)),
        "cycle_us_p99": float(np.percentile(costs, 99)),
        "cycle_us_max": float(costs.max()),
        "executor_us_per_cycle": summary.wall_s / summary.cycles * 1e6,
        "build_s": build_s,
        "max_following_error_mrad": max(summary.max_following_error_rad) * 1e3,
        "film_max_um": float(film_um.max()) if film_um is not None else None,
    }
    be.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument(
        "--gc-freeze",
        action="store_true",
        help="gc.freeze() after set-up: moves long-lived objects out of the collector's "
        "sight, removing the multi-ms generation-2 pauses from the cycle tail",
    )
    args = parser.parse_args()
    t = time.perf_counter()
    traj = plan()
    plan_s = time.perf_counter() - t
    part = workpiece_from_mesh(synthetic_panel_mesh(size=SIZE, cell_m=0.01))
    if args.gc_freeze:
        gc.collect()
        gc.freeze()
    results = [
        run(traj, part, film=False, meshcat=False),
        run(traj, part, film=True, meshcat=False),
        run(traj, part, film=True, meshcat=True),
    ]
    report = {
        "trajectory_s": traj.duration_s,
        "cycles": len(traj.time_s),
        "film_points": len(part.mesh.vertices),
        "plan_s": plan_s,
        "gc_freeze": args.gc_freeze,
        "runs": results,
    }
    if args.json:
        print(json.dumps(report, indent=1))
        return
    print(
        f"trajectory {traj.duration_s:.1f} s, {len(traj.time_s)} cycles of 4 ms, "
        f"film at {len(part.mesh.vertices)} points (planning took {plan_s:.1f} s)"
        f"{', gc frozen' if args.gc_freeze else ''}"
    )
    print(
        f"{'film':>5} {'meshcat':>7} {'RTF':>6} {'mean us':>8} {'p50 us':>7} {'p99 us':>7} "
        f"{'max us':>7} {'max err mrad':>12}"
    )
    for r in results:
        print(
            f"{r['film']!s:>5} {r['meshcat']!s:>7} {r['real_time_factor']:6.1f} "
            f"{r['cycle_us_mean']:8.0f} {r['cycle_us_p50']:7.0f} {r['cycle_us_p99']:7.0f} "
            f"{r['cycle_us_max']:7.0f} "
            f"{r['max_following_error_mrad']:12.4f}"
        )


if __name__ == "__main__":
    main()
