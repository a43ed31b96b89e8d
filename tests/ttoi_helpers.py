"""Small instance builders shared by the TTOI tests."""

from __future__ import annotations

import itertools

import numpy as np

from stack.surface.raster import Stroke
from stack.ttoi import AirMoveCost, EuclideanCost, cost_matrix, endpoint_instance, stroke_instance
from stack.ttoi.solvers import Problem


def random_problem(n: int, seed: int, home: bool = False) -> Problem:
    rng = np.random.default_rng(seed)
    s = rng.random((n, 3))
    e = s + rng.normal(size=(n, 3)) * 0.3
    inst = endpoint_instance(s, e, home=[0.5, 0.5, 1.5] if home else None)
    return Problem.build(inst, cost_matrix(EuclideanCost(), inst.points))


def brute_force(P: Problem) -> float:
    free = [k for k in range(P.n) if k != P.fixed]
    best = np.inf
    for perm in itertools.permutations(free):
        seq = np.array([P.fixed, *perm], dtype=np.int64)
        for vs in itertools.product(*[range(int(P.nvar[k])) for k in seq]):
            best = min(best, P.cost(seq, np.array(vs)))
    return best


def make_stroke(p0, p1, patch=0, index=0, normal=(0, 0, 1), step=0.01, on=True) -> Stroke:
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    n = max(2, int(np.ceil(np.linalg.norm(p1 - p0) / step)) + 1)
    t = np.linspace(0, 1, n)[:, None]
    pts = p0 + t * (p1 - p0)
    ax = np.repeat(-np.asarray(normal, float)[None], n, axis=0)
    return Stroke(patch, index, pts, ax, pts + 0.1 * ax, np.full(n, on), np.full(n, 0.25))


def raster_patch(origin, width, height, n_strokes, patch=0, zigzag=False) -> list[Stroke]:
    """Horizontal strokes on a z-up plane patch, all stored left-to-right by default."""
    ox, oy, oz = origin
    out = []
    for i in range(n_strokes):
        y = oy + (i + 0.5) * height / n_strokes
        a, b = [ox, y, oz], [ox + width, y, oz]
        if zigzag and i % 2:
            a, b = b, a
        out.append(make_stroke(a, b, patch, i))
    return out


def patch_grid(n_patches: int, seed: int = 0, strokes: int = 4) -> list[list[Stroke]]:
    rng = np.random.default_rng(seed)
    rasters = []
    for p in range(n_patches):
        o = [p % 3 * 0.6 + rng.random() * 0.1, p // 3 * 0.5 + rng.random() * 0.1, 0.0]
        rasters.append(raster_patch(o, 0.4 + 0.1 * rng.random(), 0.3, strokes, patch=p))
    return rasters


def stroke_problem(n_patches: int = 8, strokes: int = 10, seed: int = 5) -> Problem:
    """Stroke level: ``n_patches`` rasters of ``strokes`` strokes scattered on a plane."""
    rng = np.random.default_rng(seed)
    all_strokes = []
    for p in range(n_patches):
        o = [rng.random() * 2, rng.random() * 2, 0.0]
        all_strokes += raster_patch(o, 0.3, 0.2, strokes, patch=p)
    inst = stroke_instance(all_strokes)
    cost = AirMoveCost(retract=0.05)
    return Problem.build(inst, cost_matrix(cost, inst.points, inst.axes))
