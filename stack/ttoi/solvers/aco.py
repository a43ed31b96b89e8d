"""The strong default: a MAX-MIN ant colony with local search that scales to thousands.

Why not the paper's colony: it builds every tour from scratch with m = |V| ants, which is
O(|V|³) per iteration and converges to a 2-opt-improvable tour.  Here (after Stützle &
Hoos, MAX-MIN Ant System, 2000):

* start from greedy + local search: on tours of 8-61 segments (those the ants rebuild
  whole) ils' compiled descent (:class:`~stack.ttoi.solvers.ils.Descent`: in-place
  variant change, Lin-Kernighan chains, re-phasing, Or-opt of 1-3 segments;
  alpha-nearness candidates), else the Python 2-opt / Or-opt with its long-edge pass
  (:class:`~stack.ttoi.solvers.common.LocalSearch`);
* each iteration a few ants each *rebuild a window* of the best-so-far tour - the whole
  tour for small instances, a random stretch of 8-60 segments for large ones - choosing
  the next entry vertex with probability ∝ τ^α · (1/d)^β, then the local search repairs
  the result starting from the touched segments only (don't-look bits);
* MMAS pheromone: global-best deposit 1/L*, evaporation ρ, bounds [τ_min, τ_max]
  (stored lazily: one scale factor instead of decaying the whole matrix);
* stops after ``iterations`` iterations or ``stall`` iterations without improvement,
  whichever comes first - both counts, so a seed gives the same tour on any machine and
  under any load.  The wall-clock ``deadline`` is only a safety cap; if it cuts the search
  short the result is reported as ``stopped_by = "time_limit"`` (not reproducible).
"""

from __future__ import annotations

import numpy as np

from stack.errors import ConfigError
from stack.ttoi.solvers.baselines import greedy
from stack.ttoi.solvers.common import Deadline, LocalSearch, Problem


def default_iterations(n_segments: int) -> int:
    """Iteration budget used when the caller gives none: 20 + n // 16, at most 60.

    Each iteration costs about the same at any size above 61 segments (ants rebuild windows
    of at most 60): ~25-45 ms on the 2-core reference machine, ~1 s at 100 strokes, ~1.8 s
    at 500 and ~3 s at 2000 (where the tour has settled after ~30 iterations); up to 61
    segments the compiled repair makes it a few ms (hood, 18 strokes: 0.2 s an order).
    See docs/ttoi.md for the quality per budget.
    """
    return int(min(60, 20 + n_segments // 16))


def default_stall(n_segments: int) -> int:
    """Iterations without improvement after which the colony stops: max(100, 4 n)."""
    return max(100, 4 * n_segments)


def default_time_limit(n_segments: int) -> float:
    """Wall-clock safety cap used when the caller gives none: 10 s + 10 ms per segment.

    Several times what :func:`default_iterations` needs (15 s cap vs ~1.8 s at 500
    strokes, 30 s vs ~3 s at 2000), so it only ends a search on a badly overloaded host;
    at most 120 s.
    """
    return float(min(120.0, 10.0 + 0.01 * n_segments))


def _repair(P: Problem, neighbours: int, whole_tour: bool):
    """The ants' local search, ``repair(seq, var, dirty, deadline) -> (seq, var, length)``
    from the ``dirty`` segments (None: all), and whether it is compiled. Where the ants
    rebuild the ``whole_tour`` (up to 61 segments) and from 8 segments up: ils' compiled
    descent (Lin-Kernighan moves, about a hundred times faster). On larger tours the Python
    search, whose long-edge pass re-links the patches that windowed ants never see whole
    (without it: 500-2000 strokes a few % longer in air on multi-patch and corpus
    instances, measured)."""
    if whole_tour and P.n >= 8:
        from stack.ttoi.solvers.ils import Descent

        descent = Descent(P)
        return (lambda seq, var, dirty, deadline: descent(seq, var, dirty)), True
    ls = LocalSearch(P, k=neighbours)

    def python(seq, var, dirty, deadline):
        ls.load(seq, var)
        c = ls.optimise(dirty=dirty, deadline=deadline)
        return ls.seq.copy(), ls.var.copy(), c

    return python, False


def check_iterations(value, what: str = "iterations") -> int:
    """A positive whole number of iterations, else a one-line ConfigError."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ConfigError(f"{what} must be a whole number >= 1, got {value!r}")
    return int(value)


def aco(
    P: Problem,
    *,
    seed: int = 0,
    deadline: Deadline | None = None,
    time_limit: float | None = None,
    iterations: int | None = None,
    n_ants: int = 4,
    alpha: float = 1.0,
    beta: float = 3.0,
    rho: float = 0.1,
    window: tuple[int, int] = (8, 60),
    stall: int | None = None,
    neighbours: int = 10,
    return_info: bool = False,
):
    """Returns the best (seq, var) and the best-so-far length per iteration.

    ``iterations`` (default :func:`default_iterations`) and ``stall`` (default
    :func:`default_stall`) bound the search; ``time_limit`` (s, default
    :func:`default_time_limit`) is a wall-clock safety cap, its clock started after the
    first descent when that is compiled (a fresh environment compiles the kernels there,
    ~30 s here, which is not search time); ``deadline``: a cap already running instead.
    With ``return_info`` a fourth element ``{"iterations": run, "stopped_by": reason}`` is
    returned, reason one of ``"iterations"``, ``"stall"``, ``"complete"`` (n <= 3) or
    ``"time_limit"``.
    """
    rng = np.random.default_rng(seed)
    cap = default_time_limit(P.n) if time_limit is None else time_limit
    n, V = P.n, P.V
    budget = default_iterations(n) if iterations is None else check_iterations(iterations)
    stall = default_stall(n) if stall is None else check_iterations(stall, "stall")
    free_full = n - 1 <= window[1]
    repair, compiled = _repair(P, neighbours, free_full)
    dl = deadline or (None if compiled else Deadline(cap))
    best_s, best_v, best_c = repair(*greedy(P), None, dl)
    dl = dl or Deadline(cap)
    history = [best_c]

    def result(reason: str):
        info = {"iterations": len(history) - 1, "stopped_by": "time_limit" if dl.hit else reason}
        return (best_s, best_v, history, info) if return_info else (best_s, best_v, history)

    if n <= 3:
        return result("complete")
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
    since = 0
    while True:
        # the deterministic budgets first: the clock is consulted only if it can cut work
        if len(history) - 1 >= budget:
            reason = "iterations"
            break
        if since >= stall:
            reason = "stall"
            break
        if dl.over():
            reason = "time_limit"
            break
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
            dirty = seq[max(st - 1, 0) : min(st + w + 1, n)]
            seq, var, c = repair(seq, var, dirty, dl)
            if c < it_best[0]:
                it_best = (c, seq, var)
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
    return result(reason)
