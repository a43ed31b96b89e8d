"""TTOI benchmark: the default solver on instance families it was not developed on (issue 22).

Usage::

    .venv/bin/python benchmarks/bench_ttoi.py             # every stored instance, ils seeds
                                                          # 0-2 (~5 min on the 2-core host)
    .venv/bin/python benchmarks/bench_ttoi.py --quick     # seed 0 only (~2 min)
    .venv/bin/python benchmarks/bench_ttoi.py --legacy    # + the issue 4/15 sections: patch
                                                          # level, box / car rasters, GA,
                                                          # paper ACO figures, Table 1 (~10 min)
    .venv/bin/python benchmarks/bench_ttoi.py --instances uniform_500_s1,part_tray --seeds 0
    .venv/bin/python benchmarks/bench_ttoi.py --cpu-target  # ils' adaptive budget instead
                                                          # of its fixed kick count
    .venv/bin/python benchmarks/bench_ttoi.py --lkh-one-run 2  # LKH-3 itself, one run of
                                                          # 2 s per seed, up to 1000 strokes

The instances and their references live in ``benchmarks/ttoi_instances/`` (written once by
``make_families.py`` and ``make_reference.py`` there, checked here against each file's
SHA-256): the families of :mod:`stack.ttoi.families` (uniform, clustered, rasters,
multiscale, corpus skid; 500 strokes seeds 1-2, 2000 strokes seed 1), the corpus parts
alone as the planner makes them (``part_*``) and the multi-patch set of issue 15.  Each
has an LKH-3 reference (best of several elkai runs; no method of this project), the
Held-Karp bound and, where small enough, the exact optimum.  Gaps are on the **air-move
length** (what the order changes; the strokes are the same in every tour); a negative gap
means a tour shorter than LKH's.  Seconds are the solve's process CPU time
(``time.process_time``, one core: the solver is single-threaded) and wall time; the load
average is printed, because this host is shared.

Goal (issue 22): at most 1 % above the reference within 2 s at ~500 strokes, 2 % within
5 s at ~2000, on every family; ``tune`` / ``held-out`` says which families the solver's
parameters were chosen on; ``fresh`` marks held-out instances made after the third tuning
pass (multiscale and corpus seeds 4-5 at 500, seed 2 at 2000) and ``fresh, pass 5``
those made after the fifth (seeds 6-8 at 500), reported on their own.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stack.io import write_json_atomic, write_text_atomic  # noqa: E402
from stack.surface.raster import Stroke  # noqa: E402
from stack.ttoi import AirMoveCost, cost_matrix, patch_instance, stroke_instance  # noqa: E402
from stack.ttoi.convergence import plot_convergence  # noqa: E402
from stack.ttoi.solvers import Problem, solve_problem  # noqa: E402
from stack.ttoi.solvers.exact import MAX_SEGMENTS  # noqa: E402

STANDOFF = 0.10
SAMPLE = 0.01
SPEED = 0.2563  # m/s, the paper's optimised gun speed
CAP_S = 600.0  # wall-clock safety cap of every iterative run (s)

# method -> iteration budget (None: the solver's default; ga: generations, paper-aco:
# N_max).  Iterations, not seconds: the benchmark gives the same tours on any machine.
PATCH_BUDGETS: dict[str, int | None] = {
    "ils": None,
    "index": None,
    "greedy": None,
    "ga": 500,
    "paper-aco": 100,
    "aco": None,
}
STROKE_BUDGETS: dict[str, int | None] = {
    "ils": None,
    "index": None,
    "greedy": None,
    "ga": 500,
    "paper-aco": 100,  # 500 strokes: see PAPER_ACO_STROKE_ITERATIONS
    "aco": None,
}
PAPER_ACO_STROKE_ITERATIONS = {100: 100, 500: 2}  # m = |V| ants: ~5-10 s per iteration at 500
# long reference runs of aco (seeds 100, 101, ...): iterations, without a stall stop
REFERENCE_ITERATIONS = {100: 200, 500: 600, 2000: 1000}


# ---------------------------------------------------------------- instance generator
@dataclass(frozen=True)
class Face:
    """A planar rectangle: origin corner, edge vectors u (stroke direction) and v."""

    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray

    @property
    def normal(self) -> np.ndarray:
        n = np.cross(self.u, self.v)
        return n / np.linalg.norm(n)

    def split(self, nu: int, nv: int) -> list[Face]:
        return [
            Face(self.origin + i * self.u / nu + j * self.v / nv, self.u / nu, self.v / nv)
            for j in range(nv)
            for i in range(nu)
        ]


def _box_faces(lo, hi, skip_bottom=True) -> list[Face]:
    """Outward-oriented faces of an axis-aligned box (u x v = outward normal)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    dx, dy, dz = hi - lo
    X, Y, Z = np.eye(3)
    faces = [
        Face(np.array([lo[0], lo[1], hi[2]]), dx * X, dy * Y),  # top (+z)
        Face(np.array([lo[0], lo[1], lo[2]]), dx * X, dz * Z),  # front (-y)
        Face(np.array([hi[0], hi[1], lo[2]]), -dx * X, dz * Z),  # back (+y)
        Face(np.array([lo[0], hi[1], lo[2]]), -dy * Y, dz * Z),  # left (-x)
        Face(np.array([hi[0], lo[1], lo[2]]), dy * Y, dz * Z),  # right (+x)
    ]
    if not skip_bottom:
        faces.append(Face(np.array([lo[0], hi[1], lo[2]]), dx * X, -dy * Y))
    return faces


def part(kind: str):
    """(faces, obstacle mesh) of a generated part: 'box' or 'car'."""
    import trimesh

    if kind == "box":
        lo, hi = np.array([0, 0, 0.0]), np.array([1.0, 0.6, 0.5])
        mesh = trimesh.creation.box(bounds=[lo, hi])
        return _box_faces(lo, hi), mesh
    body_lo, body_hi = np.array([0, 0, 0.2]), np.array([4.0, 1.8, 1.0])
    cab_lo, cab_hi = np.array([1.4, 0.1, 1.0]), np.array([3.2, 1.7, 1.5])
    top, front, back, left, right = _box_faces(body_lo, body_hi)
    X, Y = np.eye(3)[:2]
    gap = 0.1  # keep hood / trunk strokes (and their lead-in / out) clear of the cabin
    hood = Face(top.origin, (cab_lo[0] - body_lo[0] - gap) * X, top.v)
    trunk = Face(np.array([cab_hi[0] + gap, 0, 1.0]), (body_hi[0] - cab_hi[0] - gap) * X, top.v)
    faces = [hood, trunk, front, back, left, right, *_box_faces(cab_lo, cab_hi)]
    mesh = trimesh.util.concatenate(
        [
            trimesh.creation.box(bounds=[body_lo, body_hi]),
            trimesh.creation.box(bounds=[cab_lo, cab_hi]),
        ]
    )
    return faces, mesh


def raster(face: Face, spacing: float, patch: int, lead: float = 0.03) -> list[Stroke]:
    """Parallel strokes along face.u, spaced along face.v, at the standoff (all same way)."""
    n_str = max(1, int(round(np.linalg.norm(face.v) / spacing)))
    length = np.linalg.norm(face.u)
    du = face.u / length
    n_pts = max(2, int(np.ceil((length + 2 * lead) / SAMPLE)) + 1)
    t = np.linspace(-lead, length + lead, n_pts)
    nrm = face.normal
    out = []
    for i in range(n_str):
        base = face.origin + (i + 0.5) / n_str * face.v
        surf = base + t[:, None] * du
        pts = surf + STANDOFF * nrm
        on = (t >= 0) & (t <= length)
        out.append(
            Stroke(
                patch,
                i,
                pts,
                np.repeat(-nrm[None], n_pts, axis=0),
                surf,
                on,
                np.full(n_pts, SPEED),
            )
        )
    return out


def patches(kind: str, n_patches: int) -> tuple[list[Face], object]:
    """Split the part's faces into about ``n_patches`` patches (largest face first)."""
    faces, mesh = part(kind)
    pieces = [(f, 1, 1) for f in faces]
    while len(pieces) < n_patches:
        areas = [np.linalg.norm(np.cross(f.u, f.v)) / (a * b) for f, a, b in pieces]
        i = int(np.argmax(areas))
        f, a, b = pieces[i]
        lu, lv = np.linalg.norm(f.u) / a, np.linalg.norm(f.v) / b
        pieces[i] = (f, a + 1, b) if lu >= lv else (f, a, b + 1)
        if sum(a * b for _, a, b in pieces) > n_patches:
            pieces[i] = (f, a, b)
            pieces.append(None)  # cannot split to exactly n: stop
            break
    pieces = [p for p in pieces if p is not None]
    out = [g for f, a, b in pieces for g in f.split(a, b)]
    return out[:n_patches] if len(out) >= n_patches else out, mesh


def patch_level(kind: str, n_patches: int, spacing: float = 0.07):
    faces, mesh = patches(kind, n_patches)
    return [raster(f, spacing, p) for p, f in enumerate(faces)], mesh


def stroke_level(kind: str, n_strokes: int):
    """About ``n_strokes`` strokes on the part's faces; returns (strokes, mesh)."""
    faces, mesh = part(kind)
    height = sum(np.linalg.norm(f.v) for f in faces)
    spacing = height / n_strokes
    strokes = []
    for p, f in enumerate(faces):
        strokes += raster(f, spacing, p)
    return strokes, mesh


# ---------------------------------------------------------------- reference numbers
def lower_bound(P: Problem) -> float:
    """Σ min internal length + ½ · min assignment of every vertex to a vertex of another
    segment (each vertex has exactly one air move in a tour; valid for symmetric C)."""
    from scipy.optimize import linear_sum_assignment

    if np.any(P.nvar > 2):
        return float("nan")
    used = np.flatnonzero(P.seg_of >= 0)
    D = P.C[np.ix_(used, used)].copy()
    s = P.seg_of[used]
    D[s[:, None] == s[None, :]] = 1e9
    if P.fixed >= P.n_real:  # home has two air moves: duplicate it
        h = int(np.flatnonzero(s == P.fixed)[0])
        D = np.vstack([D, D[h]])
        D = np.hstack([D, D[:, h : h + 1]])
        D[h, -1] = D[-1, h] = D[-1, -1] = 1e9
    r, c = linear_sum_assignment(D)
    return float(P.L[:, 0].sum() + 0.5 * D[r, c].sum())


CPU_S: dict[int, float] = {}  # id(tour) -> CPU seconds of the solve


def run_methods(P: Problem, methods: dict[str, int | None], seed: int = 0) -> dict:
    """method -> Tour; ``methods`` maps each method to its iteration budget (None: default)."""
    out = {}
    for m, iters in methods.items():
        c0 = time.process_time()
        out[m] = solve_problem(P, m, seed=seed, time_limit=CAP_S, iterations=iters)
        CPU_S[id(out[m])] = time.process_time() - c0
    return out


# ---------------------------------------------------------------- families (headline)
INSTANCES = Path(__file__).resolve().parent / "ttoi_instances"
#: family -> role: the solver's parameters were chosen on the "tune" families only
ROLE = {
    "uniform": "tune",
    "clustered": "tune",
    "rasters": "tune",
    "multipatch": "tune",
    "multiscale": "held-out",
    "corpus": "held-out",
    "corpus-part": "held-out",
}
#: held-out instances made after the third tuning pass (which looked at the older seeds of
#: multiscale and corpus once): reported on their own
FRESH = {
    f"{family}_{n}_s{seed}"
    for family in ("multiscale", "corpus")
    for n, seed in ((500, 4), (500, 5), (2000, 2))
}
#: held-out instances made after the fifth pass had fixed its parameters (the short
#: searches from several starts; the older held-out seeds were run while it was designed)
FRESH_5 = {f"{family}_500_s{seed}" for family in ("multiscale", "corpus") for seed in (6, 7, 8)}
#: (most strokes, CPU seconds, % above the reference) per size class; above 1000 the second
GOALS = ((1000, 2.0, 1.0), (10**9, 5.0, 2.0))


def role(stem: str, family: str) -> str:
    """How an instance took part in tuning: tune, held-out, or one of the fresh sets."""
    if stem in FRESH_5:
        return "fresh, pass 5"
    return "fresh" if stem in FRESH else ROLE.get(family, "held-out")


def goal(n: int) -> tuple[float, float]:
    """(CPU seconds, % above the reference) the issue asks for at ``n`` strokes."""
    return next((t, g) for top, t, g in GOALS if n <= top)


def stored_instances(names: list[str] | None = None) -> list[Path]:
    """Every instance file that has a reference next to it (sorted by family, size)."""
    paths = [
        p
        for p in sorted(INSTANCES.glob("*.json"))
        if not p.name.endswith(".reference.json") and p.with_suffix(".reference.json").exists()
    ]
    if names is not None:
        known = {p.stem: p for p in paths}
        missing = [n for n in names if n not in known]
        if missing:
            raise SystemExit(f"no stored instance with a reference: {', '.join(missing)}")
        paths = [known[n] for n in names]
    return paths


def load_stored(path: Path) -> tuple[Problem, dict, str]:
    """The instance as a problem (its own cost), its reference file and its family."""
    from stack.ttoi.families import load_segment_set

    sys.path.insert(0, str(INSTANCES))
    from make_reference import file_sha256

    ref = json.loads(path.with_suffix(".reference.json").read_text())
    if ref["instance_sha256"] != file_sha256(path):
        raise SystemExit(f"{path} changed since its reference was computed")
    ss = load_segment_set(path)
    inst = ss.instance()
    return Problem.build(inst, ss.cost_matrix(inst)), ref, ss.family


def bench_families(
    names: list[str] | None,
    seeds: tuple[int, ...],
    cpu_target: bool = False,
    lkh_seconds: float | None = None,
) -> list[dict]:
    """ils on every stored instance, per seed: gaps and seconds.  Default settings (the
    fixed kick count of ``default_kicks``: reproducible), or with ``cpu_target`` the
    adaptive budget (``default_cpu_target`` CPU seconds; the kicks it chose are stored,
    and replay the tour as ``--iterations``).  With ``lkh_seconds``: one LKH-3 run per
    seed instead (LKH seed 11 + seed, not one of the reference's; ``TIME_LIMIT`` that many
    seconds, its preprocessing on top), on the instances up to 1000 strokes - what the
    reference solver itself reaches in about the goal's time."""
    options = {"cpu_target": True} if cpu_target else {}
    rows = []
    paths = stored_instances(names)
    t0 = time.perf_counter()  # numba: compile (or load the cached kernels) outside the timing
    solve_problem(load_stored(paths[0])[0], "ils", iterations=10)
    print(f"ils warm-up (numba compile or cache load): {time.perf_counter() - t0:.1f} s")
    for path in paths:
        P, ref, family = load_stored(path)
        if lkh_seconds is not None and P.n_real > 1000:
            continue
        seg = float(P.L[: P.n_real, 0].sum())
        r_air = ref["reference"]["air_length_m"]
        b_air = ref["lower_bound"]["air_length_m"]
        exact = ref.get("exact")
        for seed in seeds:
            load = os.getloadavg()[0]
            c0, w0 = time.process_time(), time.perf_counter()
            if lkh_seconds is None:
                t = solve_problem(P, "ils", seed=seed, time_limit=CAP_S, **options)
            else:
                lkh = {"runs": 1, "lkh_seed": 11 + seed, "lkh_time_limit": lkh_seconds}
                t = solve_problem(P, "lkh", **lkh)
            cpu, wall = time.process_time() - c0, time.perf_counter() - w0
            air = t.total_length - seg
            row = {
                "instance": path.stem,
                "family": family,
                "role": role(path.stem, family),
                "strokes": P.n_real,
                "seed": seed,
                "air_m": air,
                "reference_air_m": r_air,
                "bound_air_m": b_air,
                "exact_air_m": None if exact is None else exact["air_length"],
                "gap_ref_pct": 100 * (air / r_air - 1),
                "gap_bound_pct": 100 * (air / b_air - 1) if b_air > 0 else float("nan"),
                "cpu_seconds": cpu,
                "wall_seconds": wall,
                "load_1min": load,
                "iterations": t.iterations,
                "stopped_by": t.stopped_by,
            }
            rows.append(row)
            print(
                f"  {path.stem:20s} seed {seed}: {row['gap_ref_pct']:+.2f} % vs the reference,"
                f" {cpu:.2f} s CPU, {wall:.2f} s wall (load {load:.1f})",
                flush=True,
            )
    return rows


def families_table(rows: list[dict], solver: str = "ils") -> list[str]:
    seeds = sorted({r["seed"] for r in rows})
    out = [
        "Per instance (air-move length; reference = LKH-3, bound = Held-Karp;"
        f" {solver}, seeds {', '.join(map(str, seeds))}; CPU = process time of the solve):",
        "",
        "| instance | family | role | strokes | air / m (best seed) | vs reference | vs bound"
        " | vs exact | kicks | CPU / s | wall / s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    by_inst: dict[str, list[dict]] = {}
    for r in rows:
        by_inst.setdefault(r["instance"], []).append(r)

    def span(xs, fmt):
        lo, hi = min(xs), max(xs)
        return fmt.format(lo) if abs(hi - lo) < 5e-3 else f"{fmt.format(lo)} … {fmt.format(hi)}"

    for name, rs in by_inst.items():
        r0 = rs[0]
        ex = ""
        if r0["exact_air_m"] is not None:
            ex = span([100 * (r["air_m"] / r0["exact_air_m"] - 1) for r in rs], "{:+.2f} %")
        out.append(
            f"| {name} | {r0['family']} | {r0['role']} | {r0['strokes']} |"
            f" {min(r['air_m'] for r in rs):.4f} |"
            f" {span([r['gap_ref_pct'] for r in rs], '{:+.2f} %')} |"
            f" {span([r['gap_bound_pct'] for r in rs], '{:+.1f} %')} | {ex} |"
            f" {span([r['iterations'] or 0 for r in rs], '{:d}')} |"
            f" {span([r['cpu_seconds'] for r in rs], '{:.2f}')} |"
            f" {span([r['wall_seconds'] for r in rs], '{:.2f}')} |"
        )
    out += [
        "",
        "Per family and size (worst and mean over instances and seeds; goal: <= 1 % within"
        " 2 s at ~500 strokes, <= 2 % within 5 s at ~2000):",
        "",
        "| family | role | strokes | instances x seeds | vs reference, worst / mean |"
        " vs bound, mean | CPU / s, max | goal |",
        "|---|---|---|---|---|---|---|---|",
    ]
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        size = "parts" if r["family"] == "corpus-part" else str(r["strokes"])
        groups.setdefault((r["family"], size, r["role"]), []).append(r)
    for (family, size, _), rs in groups.items():
        if size == "parts":
            size = f"{min(r['strokes'] for r in rs)}-{max(r['strokes'] for r in rs)}"
        t_goal, g_goal = goal(max(r["strokes"] for r in rs))
        worst = max(r["gap_ref_pct"] for r in rs)
        cpu = max(r["cpu_seconds"] for r in rs)
        ok = worst <= g_goal and cpu <= t_goal
        verdict = "met" if ok else f"missed ({worst:+.2f} % / {cpu:.2f} s)"
        out.append(
            f"| {family} | {rs[0]['role']} | {size} | {len({r['instance'] for r in rs})} x"
            f" {len({r['seed'] for r in rs})} | {worst:+.2f} / "
            f"{np.mean([r['gap_ref_pct'] for r in rs]):+.2f} % |"
            f" {np.nanmean([r['gap_bound_pct'] for r in rs]):+.1f} % | {cpu:.2f} |"
            f" {verdict} |"
        )
    return out


def bench_patch_level(quick: bool, out_dir: Path) -> list[dict]:
    rows = []
    sizes = [5, 10, 15, 30] if not quick else [5, 10]
    for kind in ("box", "car"):
        for n in sizes:
            rasters, mesh = patch_level(kind, n)
            cost = AirMoveCost(retract=0.05, obstacle=mesh)
            t0 = time.perf_counter()
            inst, _ = patch_instance(rasters, cost)
            C = cost_matrix(cost, inst.points, inst.axes)
            t_cost = time.perf_counter() - t0
            P = Problem.build(inst, C)
            inst2, _ = patch_instance(rasters, cost, any_corner=False)
            P2 = Problem.build(inst2, cost_matrix(cost, inst2.points, inst2.axes))
            budgets = dict(PATCH_BUDGETS)
            if quick:
                budgets = {m: b for m, b in budgets.items() if m not in ("ga",)}
            res = run_methods(P, budgets)
            exact = None
            if len(rasters) <= MAX_SEGMENTS:
                exact = solve_problem(P, "exact")
                res["exact"] = exact
                fixed = solve_problem(P2, "exact").total_length
            else:
                fixed = solve_problem(P2, "aco", iterations=100, time_limit=CAP_S).total_length
            best_t = min(res.values(), key=lambda t: t.total_length)
            best = best_t.total_length
            for m, t in res.items():
                rows.append(
                    {
                        "level": "patch",
                        "part": kind,
                        "size": len(rasters),
                        "method": m,
                        "total_m": t.total_length,
                        "air_m": t.transition_length,
                        "gap_pct": 100 * (t.total_length / best - 1),
                        "air_gap_pct": 100 * (t.transition_length / best_t.transition_length - 1),
                        "seconds": t.seconds,
                        "cpu_seconds": CPU_S.get(id(t), float("nan")),
                        "best_is_exact": exact is not None,
                        "fixed_corner_best_m": fixed,
                        "cost_seconds": t_cost,
                        "stopped_by": t.stopped_by,
                        "iterations": t.iterations,
                    }
                )
            if kind == "box" and len(rasters) == 5:
                plot_convergence(
                    {"paper ACO (best so far)": res["paper-aco"].history},
                    out_dir / "ttoi_paper_aco_convergence.png",
                    title="paper ACO, box part, 5 patches (cf. paper Fig. 3)",
                )
    return rows


def bench_stroke_level(quick: bool, out_dir: Path, sizes: list[int] | None = None) -> list[dict]:
    rows = []
    sizes = sizes or ([100, 500, 2000] if not quick else [100, 500])
    for kind in ("box", "car"):
        for n in sizes:
            strokes, mesh = stroke_level(kind, n)
            cost = AirMoveCost(retract=0.05, obstacle=mesh if n <= 500 else None)
            inst = stroke_instance(strokes)
            t0 = time.perf_counter()
            C = cost_matrix(cost, inst.points, inst.axes)
            t_cost = time.perf_counter() - t0
            P = Problem.build(inst, C)
            methods = dict(STROKE_BUDGETS)
            if n in PAPER_ACO_STROKE_ITERATIONS:
                methods["paper-aco"] = PAPER_ACO_STROKE_ITERATIONS[n]
            else:  # m = |V| = 4000 ants: one iteration alone takes minutes
                methods.pop("paper-aco")
            res = run_methods(P, methods)
            ref_runs = 1 if quick else 3
            ref_it = REFERENCE_ITERATIONS.get(n, 600) // (3 if quick else 1)
            refs = [
                solve_problem(
                    P, "aco", seed=100 + s, iterations=ref_it, stall=10**9, time_limit=CAP_S
                )
                for s in range(ref_runs)
            ]
            best = min([t.total_length for t in res.values()] + [t.total_length for t in refs])
            lb = lower_bound(P)
            seg = float(P.L[: P.n_real, 0].sum())
            for m, t in res.items():
                rows.append(
                    {
                        "level": "stroke",
                        "part": kind,
                        "size": len(strokes),
                        "method": m,
                        "total_m": t.total_length,
                        "air_m": t.transition_length,
                        "gap_pct": 100 * (t.total_length / best - 1),
                        "air_gap_pct": 100 * (t.transition_length / (best - seg) - 1),
                        "seconds": t.seconds,
                        "cpu_seconds": CPU_S.get(id(t), float("nan")),
                        "best_m": best,
                        "lower_bound_m": lb,
                        "cost_seconds": t_cost,
                        "stopped_by": t.stopped_by,
                        "iterations": t.iterations,
                        "reference_iterations": ref_it,
                        "reference_stopped_by": [t.stopped_by for t in refs],
                    }
                )
            if kind == "car" and n == 500:
                plot_convergence(
                    {m: res[m].history for m in ("aco", "ga", "paper-aco") if m in res},
                    out_dir / "ttoi_convergence_car500.png",
                    title="car-like part, 500 strokes",
                )
    return rows


def table1(out: list[str]) -> None:
    """Table-1-style comparison on demo:compound, when the workpiece / raster stages exist.

    Path lengths from each ordering at patch level (the paper's granularity, corners free),
    air moves around the part; spray time = whole path at the optimised constant gun speed
    (as in the paper's experiment).  The predicted film does not depend on the order, so
    its statistics are printed once.
    """
    try:
        from stack.jobs.paths import plan_paths
        from stack.scenario import PathsScenario

        res = plan_paths(PathsScenario(), part="demo:compound")
    except Exception as exc:  # the workpiece / raster stages are written elsewhere
        out.append(f"Table 1 for demo:compound skipped: {type(exc).__name__}: {exc}")
        return
    by_patch: dict[int, list[Stroke]] = {}
    for st in res.strokes:
        by_patch.setdefault(st.patch, []).append(st)
    rasters = [by_patch[k] for k in sorted(by_patch)]
    v = res.overlap.speed_m_s
    cost = AirMoveCost(retract=0.05, obstacle=res.workpiece.mesh)
    inst, _ = patch_instance(rasters, cost)
    P = Problem.build(inst, cost_matrix(cost, inst.points, inst.axes))
    out.append("")
    out.append(
        f"Table 1 (demo:compound, {len(rasters)} patches, {len(res.strokes)} strokes,"
        f" v = {v * 1000:.1f} mm/s):"
    )
    out.append("| order | total path / m | air moves / m | spray time / s | vs non-optimised |")
    out.append("|---|---|---|---|---|")
    base = None
    for m in ("index", "ga", "paper-aco", "aco", "exact"):
        t = solve_problem(P, m, time_limit=CAP_S)
        base = base or t.total_length
        out.append(
            f"| {m} | {t.total_length:.3f} | {t.transition_length:.3f} |"
            f" {t.total_length / v:.1f} | {100 * (t.total_length / base - 1):+.1f} % |"
        )
    if res.coating is not None:
        c = res.coating.samples
        out.append(
            f"predicted film at {c.samples} gauge points (any order): mean {c.mean:.1f},"
            f" min {c.min:.1f}, max {c.max:.1f} um"
        )


def convergence_figures(out_dir: Path, out: list[str]) -> None:
    """The paper's Fig. 3: paper ACO best-so-far, iteration-best and mean tour length."""
    from stack.ttoi.solvers.paper_aco import paper_aco

    for kind, n in (("box", 5), ("car", 30)):
        rasters, mesh = patch_level(kind, n)
        cost = AirMoveCost(retract=0.05, obstacle=mesh)
        inst, _ = patch_instance(rasters, cost)
        P = Problem.build(inst, cost_matrix(cost, inst.points, inst.axes))
        t0 = time.perf_counter()
        r = paper_aco(P, seed=0)
        dt = time.perf_counter() - t0
        h = r.best_per_iteration
        last = int(np.flatnonzero(h > h[-1] + 1e-12).max() + 1) if np.any(h > h[-1]) else 0
        name = f"ttoi_paper_aco_{kind}{n}.png"
        plot_convergence(
            {
                "best so far": h,
                "iteration best": r.iteration_best,
                "iteration mean": r.iteration_mean,
            },
            out_dir / name,
            title=f"paper ACO, {kind} part, {len(rasters)} patches (m = {r.ants.TL.size} ants)",
        )
        out.append(
            f"paper ACO {kind} {len(rasters)} patches: {r.length:.3f} m, last improvement at"
            f" iteration {last}, {dt:.2f} s -> {out_dir / name}"
        )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="seed 0 only")
    ap.add_argument("--seeds", metavar="N,N,...", help="ils seeds (default 0,1,2)")
    ap.add_argument("--instances", metavar="NAME,...", help="stored instances (file stems)")
    ap.add_argument(
        "--legacy",
        action="store_true",
        help="also the issue 4/15 sections (patch level, box/car rasters, figures, Table 1)",
    )
    ap.add_argument(
        "--stroke-sizes",
        metavar="N,N,...",
        help="box/car stroke-raster sizes of the legacy run (default 100,500,2000)",
    )
    ap.add_argument(
        "--cpu-target",
        action="store_true",
        help="ils with its adaptive budget (default_cpu_target CPU seconds) instead of the"
        " fixed default kick count; writes bench_ttoi_cpu.md / .json",
    )
    ap.add_argument(
        "--lkh-one-run",
        metavar="SECONDS",
        type=float,
        help="instead of ils: one LKH-3 run per seed with this TIME_LIMIT, on the instances"
        " up to 1000 strokes (needs elkai); writes bench_ttoi_lkh1.md / .json",
    )
    ap.add_argument("--out", default="benchmarks/out")
    args = ap.parse_args(argv)
    sizes = None
    if args.stroke_sizes:
        try:
            sizes = [int(x) for x in args.stroke_sizes.split(",")]
        except ValueError:
            ap.error(f"--stroke-sizes: expected comma-separated integers, got {args.stroke_sizes}")
    try:
        seeds = (0,) if args.quick else tuple(int(x) for x in (args.seeds or "0,1,2").split(","))
    except ValueError:
        ap.error(f"--seeds: expected comma-separated integers, got {args.seeds}")
    names = None if args.instances is None else args.instances.split(",")
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    load0 = os.getloadavg()
    if args.lkh_one_run is not None and not args.lkh_one_run > 0:
        ap.error(f"--lkh-one-run: expected seconds > 0, got {args.lkh_one_run}")
    fam_rows = bench_families(names, seeds, args.cpu_target, args.lkh_one_run)
    load1 = os.getloadavg()
    budget = (
        "ils budget: cpu_target (default_cpu_target: 1.65 s at 500, 4.3 s at 2000; kicks"
        " chosen per run, replayable as --iterations)"
        if args.cpu_target
        else "ils budget: default_kicks (fixed count, reproducible)"
    )
    solver = "ils"
    if args.lkh_one_run is not None:
        budget = f"LKH-3, one run per seed, TIME_LIMIT {args.lkh_one_run:g} s (instead of ils)"
        solver = "LKH-3 one run"
    lines = [
        budget,
        "",
        f"load average at start {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f},"
        f" at end {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f} (2 cores, shared)",
        "",
        *families_table(fam_rows, solver),
    ]
    rows = []
    if args.legacy:
        rows = bench_patch_level(False, out_dir) + bench_stroke_level(False, out_dir, sizes)
        lines += ["", *legacy_table(rows)]
        convergence_figures(out_dir, lines)
        table1(lines)
    stem = "bench_ttoi_cpu" if args.cpu_target else "bench_ttoi"
    stem = "bench_ttoi_lkh1" if args.lkh_one_run is not None else stem
    write_json_atomic(out_dir / f"{stem}.json", fam_rows + rows)
    lines.append(f"\nbenchmark wall time {time.perf_counter() - t_start:.0f} s")
    text = "\n".join(lines)
    write_text_atomic(out_dir / f"{stem}.md", text + "\n")
    print(text)
    return 0


def legacy_table(rows: list[dict]) -> list[str]:
    lines = [
        "| level | part | size | method | total / m | air / m | gap total | gap air | time / s"
        " | CPU / s | iterations | stop |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        its = "" if r["iterations"] is None else r["iterations"]
        lines.append(
            f"| {r['level']} | {r['part']} | {r['size']} | {r['method']} | {r['total_m']:.3f} |"
            f" {r['air_m']:.3f} | {r['gap_pct']:.2f} % | {r['air_gap_pct']:.2f} % |"
            f" {r['seconds']:.3f} | {r['cpu_seconds']:.3f} | {its} | {r['stopped_by']} |"
        )
    seen = set()
    for r in rows:
        key = (r["level"], r["part"], r["size"])
        if key in seen:
            continue
        seen.add(key)
        if r["level"] == "patch":
            best = min(x["total_m"] for x in rows if (x["level"], x["part"], x["size"]) == key)
            lines.append(
                f"{key}: best {'(exact)' if r['best_is_exact'] else '(best known)'}"
                f" {best:.3f} m with free corners vs {r['fixed_corner_best_m']:.3f} m with the"
                f" paper's fixed corner; cost matrix {r['cost_seconds']:.2f} s"
            )
        else:
            lines.append(
                f"{key}: best known {r['best_m']:.3f} m, lower bound {r['lower_bound_m']:.3f} m"
                f" ({100 * (r['best_m'] / r['lower_bound_m'] - 1):.1f} % above);"
                f" cost matrix {r['cost_seconds']:.2f} s; reference runs"
                f" {r['reference_iterations']} iterations"
                f" ({', '.join(r['reference_stopped_by'])})"
            )
    return lines


if __name__ == "__main__":
    sys.exit(main())
