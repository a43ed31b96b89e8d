"""The strong default: a MAX-MIN ant colony with local search that scales to thousands.

Why not the paper's colony: it builds every tour from scratch with m = |V| ants, which is
O(|V|³) per iteration and converges to a 2-opt-improvable tour.  Here (after Stützle &
Hoos, MAX-MIN Ant System, 2000):

* start from greedy + local search (2-opt with direction flips, Or-opt of 1-3 segments
  in either direction or any corner, in-place variant change; neighbour lists);
* each iteration a few ants each *rebuild a window* of the best-so-far tour - the whole
  tour for small instances, a random stretch of 8-60 segments for large ones - choosing
  the next entry vertex with probability ∝ τ^α · (1/d)^β, then the local search repairs
  the result starting from the touched segments only (don't-look bits);
* MMAS pheromone: global-best deposit 1/L*, evaporation ρ, bounds [τ_min, τ_max]
  (stored lazily: one scale factor instead of decaying the whole matrix);
* stops at the time limit or after ``stall`` iterations without improvement.
"""

from __future__ import annotations

import numpy as np

from stack.ttoi.solvers.baselines import greedy
from stack.ttoi.solvers.common import Deadline, LocalSearch, Problem


def default_time_limit(n_segments: int) -> float:
    """Budget used when the caller gives none: 0.3 s + 2 ms per segment, at most 30 s."""
    return float(min(30.0, 0.3 + 0.002 * n_segments))


def aco(
    P: Problem,
    *,
    seed: int = 0,
    deadline: Deadline | None = None,
    n_ants: int = 4,
    alpha: float = 1.0,
    beta: float = 3.0,
    rho: float = 0.1,
    window: tuple[int, int] = (8, 60),
    stall: int | None = None,
    neighbours: int = 10,
) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """Returns the best (seq, var) and the best-so-far length per iteration."""
    rng = np.random.default_rng(seed)
    dl = deadline or Deadline(default_time_limit(P.n))
    n, V = P.n, P.V
    ls = LocalSearch(P, k=neighbours)
    ls.load(*greedy(P))
    best_c = ls.optimise(deadline=dl)
    best_s, best_v = ls.seq.copy(), ls.var.copy()
    history = [best_c]
    if n <= 3:
        return best_s, best_v, history
    stall = stall if stall is not None else max(100, 4 * n)
    M = P.C.shape[0]
    scale_d = float(np.median(P.C[P.C > 0])) if np.any(P.C > 0) else 1.0
    tau = np.ones((M, M), np.float32)  # effective pheromone = clip(tau * s, lo, hi)
    s = 1.0

    def bounds(c):
        hi = 1.0 / (rho * c)
        return hi / (2.0 * n), hi

    lo_t, hi_t = bounds(best_c)
    s = hi_t  # start at tau_max everywhere (MMAS)
    valid = np.arange(V)[None, :] < P.nvar[:, None]
    free_full = n - 1 <= window[1]
    since = 0
    while not dl.over() and since < stall:
        it_best = (np.inf, None, None)
        for _ in range(n_ants):
            if dl.over():
                break
            if free_full:
                st, w = 1, n - 1
            else:
                w = int(rng.integers(window[0], window[1] + 1))
                st = int(rng.integers(1, n - w + 1))
            seq, var = best_s.copy(), best_v.copy()
            rem = list(seq[st : st + w])
            remaining = np.zeros(n, bool)
            remaining[rem] = True
            cur = P.ext[seq[st - 1], var[st - 1]]
            for p in range(st, st + w):
                ks = np.flatnonzero(remaining)
                ents = P.ent[ks]  # (r, V)
                d = P.C[cur, ents] / scale_d + 1e-9
                t = np.clip(tau[cur, ents] * s, lo_t, hi_t)
                wgt = (t**alpha) * d ** (-beta) * valid[ks]
                c = np.cumsum(wgt.ravel())
                i = min(int(np.searchsorted(c, rng.random() * c[-1])), c.size - 1)
                k, v = ks[i // V], i % V
                seq[p], var[p] = k, v
                remaining[k] = False
                cur = P.ext[k, v]
            ls.load(seq, var)
            dirty = seq[max(st - 1, 0) : min(st + w + 1, n)]
            c = ls.optimise(dirty=dirty, deadline=dl)
            if c < it_best[0]:
                it_best = (c, ls.seq.copy(), ls.var.copy())
        if it_best[0] < best_c - 1e-12 * best_c:
            best_c, best_s, best_v = it_best
            lo_t, hi_t = bounds(best_c)
            since = 0
        else:
            since += 1
        history.append(best_c)
        # MMAS update: evaporate everything (lazily), deposit on the global best
        s *= 1.0 - rho
        if s < 1e-20:
            tau *= np.float32(s)
            s = 1.0
        a, b = P.ent[best_s, best_v], P.ext[best_s, best_v]
        fr, to = b, np.roll(a, -1)
        add = np.float32(1.0 / (best_c * s))
        tau[fr, to] += add
        tau[to, fr] += add
    return best_s, best_v, history
