"""Write the multi-patch instances and their independent reference + lower bound (run once).

Usage::

    .venv/bin/python benchmarks/ttoi_instances/make_reference.py [--sizes 100,500,2000]

For each size: ``multipatch_<n>.json`` (the ``spraystack order`` format, mm) from
:func:`stack.ttoi.instances.multipatch` with seed 1, and ``multipatch_<n>.reference.json``:
the best of LKH-3 (elkai, ``pip install spray-stack[bench]``) runs with several LKH seeds
(each ``runs`` runs of the default number of trials), and the Held-Karp bound
(:mod:`stack.ttoi.bound`, subgradient ascent seeded with that tour's length).  Costs are the
Euclidean distances of the file's (rounded) coordinates, as ``spraystack order`` uses them.
Takes ~1 min at 500 strokes and ~10-20 min at 2000 on the 2-core reference machine.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from stack.cli.order import load_instance  # noqa: E402
from stack.io import write_json_atomic  # noqa: E402
from stack.ttoi import EuclideanCost, cost_matrix  # noqa: E402
from stack.ttoi.bound import held_karp_bound  # noqa: E402
from stack.ttoi.instances import instance_json, multipatch  # noqa: E402
from stack.ttoi.solvers import Problem  # noqa: E402
from stack.ttoi.solvers.lkh import solve_lkh  # noqa: E402

HERE = Path(__file__).resolve().parent
SEED = 1
#: size -> (LKH seeds, runs per seed)
LKH_BUDGET = {100: (5, 10), 500: (4, 10), 2000: (2, 3)}


def instance_path(n: int) -> Path:
    return HERE / f"multipatch_{n}.json"


def reference_path(n: int) -> Path:
    return HERE / f"multipatch_{n}.reference.json"


def file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def problem(n: int) -> Problem:
    inst, _, _ = load_instance(instance_path(n))
    return Problem.build(inst, cost_matrix(EuclideanCost(), inst.points))


def make(n: int) -> dict:
    path = instance_path(n)
    write_json_atomic(path, instance_json(multipatch(n, seed=SEED)))
    P = problem(n)
    seg = float(P.L[: P.n, 0].sum())
    seeds, runs = LKH_BUDGET.get(n, (2, 5))
    best = None
    t0 = time.perf_counter()
    for s in range(1, seeds + 1):
        seq, var = solve_lkh(P, runs=runs, lkh_seed=s)
        air = P.cost(seq, var) - seg
        print(f"  n={n} LKH seed {s}: air {air:.4f} m", flush=True)
        if best is None or air < best[0]:
            best = (air, seq, var)
    t_lkh = time.perf_counter() - t0
    t0 = time.perf_counter()
    bound = held_karp_bound(P, upper=best[0], iterations=3000)
    t_hk = time.perf_counter() - t0
    air, seq, var = best
    ref = {
        "instance": path.name,
        "instance_sha256": file_sha256(path),
        "units": "m",
        "segment_length_m": seg,
        "reference": {
            "solver": "LKH-3 (elkai 2.0.1), big-M 2n-node transform",
            "lkh_seeds": seeds,
            "runs_per_seed": runs,
            "seconds": round(t_lkh, 1),
            "air_length_m": air,
            "total_length_m": air + seg,
            "tour": [[int(k), int(v)] for k, v in zip(seq, var, strict=True)],
        },
        "lower_bound": {
            "method": "Held-Karp 1-tree with forced segment edges, subgradient ascent",
            "iterations": bound.iterations,
            "seconds": round(t_hk, 1),
            "air_length_m": bound.air,
            "total_length_m": bound.total,
        },
    }
    write_json_atomic(reference_path(n), ref)
    print(f"n={n}: reference air {air:.4f} m, bound {bound.air:.4f} m", flush=True)
    return ref


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="100,500,2000")
    args = ap.parse_args(argv)
    for n in (int(x) for x in args.sizes.split(",")):
        make(n)
    return 0


if __name__ == "__main__":
    sys.exit(main())
