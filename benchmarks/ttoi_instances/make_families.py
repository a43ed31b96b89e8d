"""Write the issue-22 instance families and their LKH-3 reference + Held-Karp bound (run once).

Usage::

    .venv/bin/python benchmarks/ttoi_instances/make_families.py            # everything missing
    .venv/bin/python benchmarks/ttoi_instances/make_families.py --only uniform_500_s1 --force
    .venv/bin/python benchmarks/ttoi_instances/make_families.py --only corpus_2000_s1 \
        --lkh-budget 1,2 --note "why fewer runs"      # a smaller LKH budget at 2000, noted

Instances (:mod:`stack.ttoi.families`; seeds 1 and 2 at 500 strokes, seed 1 at 2000, and
seed 3 at 500 of the held-out families, made after the solver was tuned; seeds 4-5 at 500
and 2 at 2000 of them after its third tuning pass, seeds 6-8 at 500 after its fifth):
``<family>_<n>_s<seed>.json`` for the families uniform, clustered, rasters, multiscale and
corpus (copies of the corpus parts' stroke sets on a skid).  The corpus stroke sets come
from the planner itself: every part of :mod:`stack.surface.corpus` through
``plan_paths`` with its own config, once with the standard gun (60 mm spray radius) and
once with a detail gun (30 mm), cached in ``corpus_strokes.json``; each part alone (the
standard gun, air moves around the part as ``plan`` prices them, stored as a matrix) is
``part_<name>.json``.

Next to each instance, ``.reference.json``: the best of several LKH-3 runs (elkai, ``pip
install spray-stack[bench]``; LKH seeds x runs of the default trials, see
:data:`LKH_BUDGET`), the exact DP optimum where the instance is small enough, and the
Held-Karp bound (:mod:`stack.ttoi.bound`, 3000 subgradient steps).  Checked by the benchmark
against the instance file's SHA-256.  Takes ~1 h on the 2-core machine, mostly LKH at 2000
strokes (its O(N^2) candidate ascent on 4000 nodes).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from make_reference import file_sha256  # noqa: E402

from stack.io import write_json_atomic, write_text_atomic  # noqa: E402
from stack.ttoi import families  # noqa: E402
from stack.ttoi.bound import held_karp_bound  # noqa: E402
from stack.ttoi.solvers import Problem  # noqa: E402
from stack.ttoi.solvers.exact import MAX_SEGMENTS, solve_exact  # noqa: E402
from stack.ttoi.solvers.lkh import solve_lkh  # noqa: E402

HERE = Path(__file__).resolve().parent
STROKES = HERE / "corpus_strokes.json"
#: strokes -> (LKH seeds, runs per seed); LKH's default trials (= nodes) per run
LKH_BUDGET = {500: (3, 10), 2000: (2, 3)}
#: (strokes, seed) of every generated instance; seed 3 of the held-out families was made
#: after the issue-22 parameters were fixed (never seen while tuning); seeds 4-5 at 500 and
#: seed 2 at 2000 after the third pass, which ran seeds 1-3 of multiscale (docs/ttoi.md);
#: seeds 6-8 at 500 after the fifth pass had fixed its parameters
SIZES = ((500, 1), (500, 2), (2000, 1))
_FRESH = ((500, 3), (500, 4), (500, 5), (2000, 2), (500, 6), (500, 7), (500, 8))
FRESH = {"multiscale": _FRESH, "corpus": _FRESH}
#: the detail gun's spray radius (mm) for the second set of corpus strokes
DETAIL_RADIUS_MM = 30.0


def write_compact(path: Path, data) -> None:
    write_text_atomic(path, json.dumps(data, separators=(",", ":")) + "\n")


def instance_name(family: str, n: int, seed: int) -> str:
    return f"{family}_{n}_s{seed}"


def corpus_stroke_sets(force: bool = False) -> list[families.StrokeSet]:
    """Every corpus part through the planner's paths stage, standard and detail gun."""
    if STROKES.exists() and not force:
        return [families.StrokeSet.from_json(d) for d in json.loads(STROKES.read_text())]
    from stack.config import PathsConfig, parse_config

    from stack.errors import PlanningError
    from stack.jobs.paths import plan_paths
    from stack.surface.corpus import write_corpus
    from stack.ttoi import AirMoveCost, stroke_instance

    sets = []
    with tempfile.TemporaryDirectory() as tmp:
        for part in write_corpus(tmp):
            for gun, radius in (("standard", None), ("detail", DETAIL_RADIUS_MM)):
                config = json.loads(json.dumps(part.config))
                if radius is not None:
                    config.setdefault("paint", {})["radius_mm"] = radius
                cfg = parse_config(config, PathsConfig, part.name)
                t0 = time.perf_counter()
                res = plan_paths(cfg, part=part.path, units=part.units)
                print(
                    f"  {part.name} ({gun} gun): {len(res.strokes)} strokes,"
                    f" {time.perf_counter() - t0:.1f} s",
                    flush=True,
                )
                sets.append(families.StrokeSet.from_strokes(f"{part.name}/{gun}", res.strokes))
                if gun == "standard":  # the part alone, priced as plan prices it
                    inst = stroke_instance(res.strokes)
                    try:
                        matrix = AirMoveCost(retract=0.05, obstacle=res.workpiece.mesh).matrix(
                            inst.points, inst.axes
                        )
                    except PlanningError as exc:  # as plan would fail: price it straight
                        print(f"  {part.name}: {exc}; straight air moves instead", flush=True)
                        matrix = AirMoveCost(retract=0.05).matrix(inst.points, inst.axes)
                    ss = families.SegmentSet(
                        "corpus-part",
                        0,
                        inst.points[0::2],
                        inst.points[1::2],
                        np.zeros(len(res.strokes), np.int64),
                        lengths=np.array([s.length_m for s in res.strokes]),
                        start_axes=inst.axes[0::2],
                        end_axes=inst.axes[1::2],
                        matrix=matrix,
                    )
                    write_compact(HERE / f"part_{part.name}.json", families.segment_set_json(ss))
    write_compact(STROKES, [s.to_json() for s in sets])
    return sets


def build_instance(family: str, n: int, seed: int, sets) -> Path:
    if family == "corpus":
        ss = families.corpus_skid(sets, n, seed=seed)
    else:
        ss = families.GENERATORS[family](n, seed=seed)
    path = HERE / f"{instance_name(family, n, seed)}.json"
    write_compact(path, families.segment_set_json(ss))
    return path


def problem(path: Path) -> Problem:
    ss = families.load_segment_set(path)
    inst = ss.instance()
    return Problem.build(inst, ss.cost_matrix(inst))


def make_reference(
    path: Path, budget: tuple[int, int] | None = None, note: str | None = None
) -> dict:
    """LKH-3 best of seeds x runs (+ the exact optimum if small) and the Held-Karp bound.

    ``budget`` (LKH seeds, runs per seed) overrides :data:`LKH_BUDGET`; ``note`` says why,
    in the reference file.
    """
    P = problem(path)
    seg = float(P.L[: P.n_real, 0].sum())
    n = P.n_real
    seeds, runs = budget or LKH_BUDGET.get(n, (3, 10) if n < 1000 else (2, 3))
    best, t0 = None, time.perf_counter()
    c0 = time.process_time()
    for s in range(1, seeds + 1):
        seq, var = solve_lkh(P, runs=runs, lkh_seed=s)
        air = P.cost(seq, var) - seg
        print(f"  {path.stem} LKH seed {s}: air {air:.6f}", flush=True)
        if best is None or air < best[0]:
            best = (air, seq, var)
    t_lkh, c_lkh = time.perf_counter() - t0, time.process_time() - c0
    air, seq, var = best
    exact = None
    if P.n - 1 <= MAX_SEGMENTS:
        eseq, evar, etotal = solve_exact(P)
        exact = {"air_length": etotal - seg, "total_length": etotal}
    t0 = time.perf_counter()
    bound = held_karp_bound(P, upper=air, iterations=3000)
    ref = {
        "instance": path.name,
        "instance_sha256": file_sha256(path),
        "units": "m",
        "strokes": n,
        "segment_length_m": seg,
        "reference": {
            "solver": "LKH-3 (elkai 2.0.1), big-M 2n-node transform",
            "lkh_seeds": seeds,
            "runs_per_seed": runs,
            "seconds": round(t_lkh, 1),
            "cpu_seconds": round(c_lkh, 1),
            "air_length_m": air,
            "total_length_m": air + seg,
            "tour": [[int(k), int(v)] for k, v in zip(seq, var, strict=True)],
            **({"note": note} if note else {}),
        },
        "exact": exact,
        "lower_bound": {
            "method": "Held-Karp 1-tree with forced segment edges, subgradient ascent",
            "iterations": bound.iterations,
            "seconds": round(time.perf_counter() - t0, 1),
            "air_length_m": bound.air,
            "total_length_m": bound.total,
        },
    }
    write_json_atomic(path.with_suffix(".reference.json"), ref)
    print(f"{path.stem}: LKH {air:.6f}, bound {bound.air:.6f}, {t_lkh:.0f} s", flush=True)
    return ref


def all_instances() -> list[Path]:
    """The single corpus parts, then every family at every (size, seed)."""
    paths = sorted(p for p in HERE.glob("part_*.json") if ".reference" not in p.name)
    for family in families.FAMILIES:
        for n, seed in SIZES + FRESH.get(family, ()):
            paths.append(HERE / f"{instance_name(family, n, seed)}.json")
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", help="comma-separated instance names (file stems)")
    ap.add_argument("--force", action="store_true", help="rebuild even if the files exist")
    ap.add_argument("--no-reference", action="store_true", help="write the instances only")
    ap.add_argument(
        "--lkh-budget",
        metavar="SEEDS,RUNS",
        help="LKH seeds and runs per seed for the 2000-stroke instances (default 2,3)",
    )
    ap.add_argument("--note", help="why the budget differs (stored in the reference file)")
    args = ap.parse_args(argv)
    budget = None
    if args.lkh_budget:
        try:
            seeds, runs = (int(x) for x in args.lkh_budget.split(","))
        except ValueError:
            ap.error(f"--lkh-budget: expected SEEDS,RUNS (two integers), got {args.lkh_budget!r}")
        budget = (seeds, runs)
    sets = corpus_stroke_sets(args.force and args.only is None)
    only = None if args.only is None else set(args.only.split(","))
    for path in all_instances():
        if only is not None and path.stem not in only:
            continue
        generated = not path.stem.startswith("part_")
        if generated and (args.force or not path.exists()):
            family, n, seed = path.stem.rsplit("_", 2)
            build_instance(family, int(n), int(seed[1:]), sets)
        ref = path.with_suffix(".reference.json")
        if args.no_reference:
            continue
        if ref.exists() and not args.force:
            if json.loads(ref.read_text())["instance_sha256"] == file_sha256(path):
                continue
        big = budget is not None and generated and int(path.stem.rsplit("_", 2)[1]) >= 1000
        make_reference(path, budget if big else None, args.note if big else None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
