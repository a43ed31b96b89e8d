"""Held-Karp lower bound of the air-move length (1-tree with subgradient ascent).

The TTOI instance of two-ended segments is a TSP on the 2n end vertices in which every
segment's two ends are joined by a forced edge (weight 0: the strokes are run whatever the
order).  Every such tour is a *1-tree containing the forced edges*: a spanning tree on all
vertices but a special one s, plus two edges at s (s's forced edge and one air edge; two air
edges if s is the home vertex).  So the cheapest such 1-tree under weights
c(i, j) + pi_i + pi_j, minus 2 * sum(pi), is a lower bound for any pi; subgradient ascent
(pi += t * (degree - 2), Polyak steps towards an upper bound) pushes it up towards the
subtour-LP value.  Forced edges never close a cycle (they are a matching), so Prim with
their keys at -inf gives the constrained tree.  The pi also make alpha-nearness
candidates sharper (LKH's trick), which :mod:`stack.ttoi.solvers.ils` can use.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from stack.errors import ConfigError
from stack.ttoi.solvers.common import Problem


@njit(cache=True)
def _one_tree(C, seg_of, forced, pi, s, deg):
    """Weight of the cheapest 1-tree with the forced edges; fills vertex degrees ``deg``."""
    M = C.shape[0]
    key = np.full(M, np.inf)
    parent = np.full(M, -1, np.int64)
    done = np.zeros(M, np.bool_)
    for i in range(M):
        deg[i] = 0
        if seg_of[i] < 0 or i == s:
            done[i] = True
    r = -1
    for i in range(M):
        if not done[i]:
            r = i
            break
    total = 0.0
    key[r] = 0.0
    while True:
        u, best = -1, np.inf
        for i in range(M):
            if not done[i] and key[i] < best:
                best, u = key[i], i
        if u < 0:
            break
        done[u] = True
        if parent[u] >= 0:
            pu = parent[u]
            w = pi[u] + pi[pu] + (0.0 if forced[u] == pu else C[u, pu])
            total += w
            deg[u] += 1
            deg[pu] += 1
        for i in range(M):
            if done[i]:
                continue
            c = -np.inf if forced[u] == i else C[u, i] + pi[u] + pi[i]
            if c < key[i]:
                key[i] = c
                parent[i] = u
    # the special vertex: its forced edge (if any) and the cheapest one or two air edges
    if forced[s] >= 0:
        total += pi[s] + pi[forced[s]]
        deg[s] += 1
        deg[forced[s]] += 1
    j1, j2, c1, c2 = -1, -1, np.inf, np.inf
    for j in range(M):
        if seg_of[j] < 0 or j == s or j == forced[s]:
            continue
        c = C[s, j] + pi[s] + pi[j]
        if c < c1:
            j2, c2, j1, c1 = j1, c1, j, c
        elif c < c2:
            j2, c2 = j, c
    total += c1
    deg[s] += 1
    deg[j1] += 1
    if forced[s] < 0:
        total += c2
        deg[s] += 1
        deg[j2] += 1
    return total


@njit(cache=True)
def _ascent(C, seg_of, forced, s, upper, iterations, pi):
    M = C.shape[0]
    deg = np.zeros(M, np.int64)
    best, best_pi = -np.inf, pi.copy()
    lam, stall = 2.0, 0
    for _ in range(iterations):
        w = _one_tree(C, seg_of, forced, pi, s, deg)
        lb = w - 2.0 * pi[seg_of >= 0].sum()
        if lb > best:
            best, best_pi, stall = lb, pi.copy(), 0
        else:
            stall += 1
            if stall >= 20:
                lam *= 0.5
                stall = 0
        norm = 0.0
        for i in range(M):
            if seg_of[i] >= 0:
                norm += (deg[i] - 2) ** 2
        if norm == 0.0 or lam < 1e-6:
            break  # the 1-tree is a tour: the bound is exact
        t = lam * (upper - lb) / norm
        for i in range(M):
            if seg_of[i] >= 0:
                pi[i] += t * (deg[i] - 2)
    return best, best_pi


@dataclass(frozen=True)
class HeldKarpBound:
    """``air`` lower bound of the air-move length (cost units); ``total`` adds the segment
    lengths; ``pi`` the vertex penalties reached; ``iterations`` run."""

    air: float
    total: float
    pi: np.ndarray
    iterations: int


def held_karp_bound(P: Problem, upper: float, iterations: int = 1000) -> HeldKarpBound:
    """Held-Karp bound of ``P``'s air-move length; ``upper`` is a known tour's air length
    (it only sets the step size).  Two-ended segments only."""
    if np.any(P.nvar > 2):
        raise ConfigError("the Held-Karp bound needs two-ended segments (no patch corners)")
    M = P.C.shape[0]
    forced = np.full(M, -1, np.int64)
    for k in range(P.n):
        i, j = int(P.ent[k, 0]), int(P.ext[k, 0])
        if i != j:
            forced[i], forced[j] = j, i
    seg_of = np.ascontiguousarray(P.seg_of, np.int64)
    s = int(P.ent[P.fixed, 0])
    C = np.ascontiguousarray(P.C, np.float64)
    lb, pi = _ascent(C, seg_of, forced, s, float(upper), int(iterations), np.zeros(M))
    seg = float(P.L[np.arange(P.n), 0].sum())
    return HeldKarpBound(float(lb), float(lb) + seg, pi, int(iterations))
