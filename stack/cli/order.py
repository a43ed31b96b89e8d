"""``spraystack order INSTANCE.json``: order segments of a JSON instance into a tour.

INSTANCE.json: ``{"units": "mm", "segments": [{"start": [x, y, z], "end": [x, y, z]}, ...],
"home": [x, y, z]}`` (home optional).  The transition cost is the straight Euclidean
distance between end points; all reported lengths are in the instance's units.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from stack.errors import ConfigError
from stack.ttoi.costs import EuclideanCost, cost_matrix
from stack.ttoi.graph import Instance, endpoint_instance
from stack.ttoi.instances import UNITS
from stack.ttoi.solvers import METHODS, Problem, solve_problem


def _vec3(x, where: str) -> list[float]:
    if not isinstance(x, list) or len(x) != 3:
        raise ConfigError(f"{where}: expected [x, y, z]")
    for c in x:
        if isinstance(c, bool) or not isinstance(c, int | float):
            raise ConfigError(f"{where}: coordinates must be numbers, got {c!r}")
        if not math.isfinite(c):
            raise ConfigError(f"{where}: coordinates must be finite, got {c}")
    return [float(c) for c in x]


def load_instance(path: str | Path) -> tuple[Instance, str, float]:
    """Read and validate a JSON instance; returns (instance in metres, units, metres/unit)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    if not text.strip():
        raise ConfigError(f"{path}: file is empty")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be an object with 'units' and 'segments'")
    units = data.get("units")
    if units not in UNITS:
        raise ConfigError(f"{path}: 'units' must be one of {', '.join(UNITS)}, got {units!r}")
    segs = data.get("segments")
    if not isinstance(segs, list) or not segs:
        raise ConfigError(f"{path}: 'segments' must be a non-empty list")
    starts, ends = [], []
    for i, s in enumerate(segs):
        if not isinstance(s, dict) or "start" not in s or "end" not in s:
            raise ConfigError(f"{path}: segment {i} must be an object with 'start' and 'end'")
        starts.append(_vec3(s["start"], f"{path}: segment {i} start"))
        ends.append(_vec3(s["end"], f"{path}: segment {i} end"))
    home = None
    if data.get("home") is not None:
        home = np.array(_vec3(data["home"], f"{path}: home")) * UNITS[units]
    scale = UNITS[units]
    try:
        inst = endpoint_instance(
            np.array(starts) * scale, np.array(ends) * scale, home=home, min_length=1e-12
        )
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc
    return inst, units, scale


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("instance", help="instance JSON file (units, segments, optional home)")
    parser.add_argument(
        "--method",
        default="ils",
        choices=list(METHODS),
        help="solver (default ils): " + "; ".join(f"{k}: {v}" for k, v in METHODS.items()),
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument(
        "--iterations",
        type=int,
        default=None,
        metavar="N",
        help="search budget of ils / aco / paper-aco / ga (ils: kicks, aco: iterations, default"
        " by instance size; paper-aco: N_max, default 100; ga: generations, default 500): the same"
        " seed gives the same tour on any machine",
    )
    parser.add_argument(
        "--time-limit",
        type=float,
        default=None,
        metavar="S",
        help="wall-clock safety cap in seconds for aco / paper-aco / ga (aco default: by"
        " instance size); if it cuts the search short the tour depends on machine load"
        " and 'stopped by' says time_limit",
    )
    parser.add_argument(
        "--convergence",
        metavar="FILE.png",
        help="plot best tour length per iteration (format from the suffix; no suffix: PNG"
        " under exactly that name)",
    )
    parser.add_argument("--json", action="store_true", help="print the result as JSON")


def run(args: argparse.Namespace) -> int:
    if args.time_limit is not None and not (math.isfinite(args.time_limit) and args.time_limit > 0):
        raise ConfigError(f"--time-limit must be > 0 seconds, got {args.time_limit}")
    if args.iterations is not None and args.iterations < 1:
        raise ConfigError(f"--iterations must be >= 1, got {args.iterations}")
    if args.convergence and args.method not in ("ils", "aco", "paper-aco", "ga"):
        raise ConfigError("--convergence needs an iterative method (ils, aco, paper-aco or ga)")
    if args.convergence:
        from stack.ttoi.convergence import figure_format

        figure_format(args.convergence)  # refuse a bad suffix before solving
    inst, units, scale = load_instance(args.instance)
    C = cost_matrix(EuclideanCost(), inst.points)
    P = Problem.build(inst, C)
    tour = solve_problem(
        P, args.method, seed=args.seed, time_limit=args.time_limit, iterations=args.iterations
    )
    trans, total = tour.transition_length / scale, tour.total_length / scale
    if args.convergence:
        from stack.ttoi.convergence import plot_convergence

        plot_convergence(
            {args.method: tour.history / scale},
            args.convergence,
            unit=units,
            title=f"{Path(args.instance).name}: {args.method}",
        )
    if args.json:
        out = {
            "tour": [{"segment": v.segment, "reversed": v.reversed} for v in tour.visits],
            "transition_length": trans,
            "total_length": total,
            "method": args.method,
            "seconds": tour.seconds,
            "stopped_by": tour.stopped_by,
            "iterations": tour.iterations,
            "units": units,
        }
        print(json.dumps(out))
    else:
        order = " ".join(f"{v.segment}{'r' if v.reversed else ''}" for v in tour.visits)
        print(f"method:            {args.method}")
        print(f"segments:          {len(tour.visits)}")
        print(f"air-move length:   {trans:.6g} {units}")
        print(f"total length:      {total:.6g} {units}")
        print(f"solver time:       {tour.seconds:.3f} s")
        stop = tour.stopped_by
        if tour.iterations is not None:
            stop += f" after {tour.iterations} iterations"
        if tour.stopped_by == "time_limit":
            stop += " (cut short by the wall clock: not reproducible)"
        print(f"stopped by:        {stop}")
        print(f"order (r=reversed): {order}")
    return 0
