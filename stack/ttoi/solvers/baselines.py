"""Baselines of the paper's comparison: non-optimised order, greedy nearest neighbour, GA.

The GA is the classic one of the paper's refs [5, 6]: permutation + variant genome,
tournament selection, order crossover (OX), inversion/swap mutation on the order and
direction mutation on the variants, elitism.  No local search - it is a baseline.
"""

from __future__ import annotations

import numpy as np

from stack.ttoi.solvers.common import Deadline, Problem


def index_order(P: Problem) -> tuple[np.ndarray, np.ndarray]:
    """Segments in index order (the non-optimised trajectory).

    Patch rasters keep their base corner (as the paper's non-optimised order);
    two-ended segments are run boustrophedon: each is entered at its end nearer the
    previous exit.
    """
    seq = np.r_[P.fixed, [k for k in range(P.n) if k != P.fixed]].astype(np.int64)
    var = np.zeros(P.n, np.int64)
    for p in range(1, P.n):
        k = seq[p]
        if P.nvar[k] == 2:
            prev = P.ext[seq[p - 1], var[p - 1]]
            var[p] = int(P.C[prev, P.ent[k, 1]] < P.C[prev, P.ent[k, 0]])
    return seq, var


def greedy(P: Problem, start_variant: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Nearest neighbour: from the fixed segment, always go to the cheapest next entry."""
    n, V = P.n, P.V
    visited = np.zeros(n, bool)
    seq = np.empty(n, np.int64)
    var = np.empty(n, np.int64)
    seq[0], var[0] = P.fixed, start_variant % P.nvar[P.fixed]
    visited[P.fixed] = True
    valid = np.arange(V)[None, :] < P.nvar[:, None]
    cur = P.ext[seq[0], var[0]]
    for p in range(1, n):
        c = P.C[cur][P.ent] + P.L - P.L.min(axis=1, keepdims=True)
        c[visited] = np.inf
        c[~valid] = np.inf
        k, v = divmod(int(np.argmin(c)), V)
        seq[p], var[p] = k, v
        visited[k] = True
        cur = P.ext[k, v]
    return seq, var


def _ox(p1: np.ndarray, p2: np.ndarray, rng: np.random.Generator, n_ids: int) -> np.ndarray:
    m = len(p1)
    a, b = sorted(rng.choice(m + 1, 2, replace=False))
    inmid = np.zeros(n_ids, bool)
    inmid[p1[a:b]] = True
    p2r = np.roll(p2, -b)
    child = np.empty(m, np.int64)
    child[a:b] = p1[a:b]
    slots = np.roll(np.arange(m), -b)
    slots = slots[(slots < a) | (slots >= b)]
    child[slots] = p2r[~inmid[p2r]]
    return child


def genetic(
    P: Problem,
    *,
    seed: int = 0,
    pop_size: int = 100,
    generations: int = 500,
    p_cross: float = 0.9,
    p_mut: float = 0.3,
    tournament: int = 3,
    elite: int = 2,
    deadline: Deadline | None = None,
    return_info: bool = False,
):
    """Plain GA; returns the best (seq, var) and the best-so-far length per generation.

    ``generations`` is the (deterministic) budget, ``deadline`` an optional wall-clock
    safety cap.  With ``return_info`` a fourth element ``{"iterations": generations run,
    "stopped_by": "iterations" | "complete" | "time_limit"}`` is returned.
    """
    rng = np.random.default_rng(seed)
    n = P.n
    free = np.array([k for k in range(n) if k != P.fixed], np.int64)
    m = len(free)
    if m < 2:
        seq, var = greedy(P)
        history = [P.cost(seq, var)]
        info = {"iterations": 0, "stopped_by": "complete"}
        return (seq, var, history, info) if return_info else (seq, var, history)
    perms = np.array([rng.permutation(free) for _ in range(pop_size)])
    vars_ = rng.integers(0, 4, size=(pop_size, n)) % P.nvar[None, :]

    def fitness(perms, vars_):
        seqs = np.hstack([np.full((len(perms), 1), P.fixed), perms])
        return P.costs(seqs, np.take_along_axis(vars_, seqs, axis=1))

    fit = fitness(perms, vars_)
    history = [float(fit.min())]
    for _ in range(generations):
        if deadline is not None and deadline.over():
            break
        order = np.argsort(fit)
        new_p, new_v = [perms[i] for i in order[:elite]], [vars_[i] for i in order[:elite]]
        while len(new_p) < pop_size:
            cand = rng.integers(0, pop_size, size=(2, tournament))
            i1, i2 = (c[np.argmin(fit[c])] for c in cand)
            if rng.random() < p_cross:
                child = _ox(perms[i1], perms[i2], rng, n)
                mix = rng.random(n) < 0.5
                cv = np.where(mix, vars_[i1], vars_[i2])
            else:
                child, cv = perms[i1].copy(), vars_[i1].copy()
            if rng.random() < p_mut:  # inversion of a sub-sequence
                a, b = sorted(rng.choice(m + 1, 2, replace=False))
                child[a:b] = child[a:b][::-1]
            if rng.random() < p_mut:  # swap two segments
                i, j = rng.choice(m, 2, replace=False)
                child[i], child[j] = child[j], child[i]
            flip = rng.random(n) < max(1.0 / n, 0.02)  # direction / corner mutation
            cv = np.where(flip, rng.integers(0, 4, n) % P.nvar, cv)
            new_p.append(child)
            new_v.append(cv)
        perms, vars_ = np.array(new_p), np.array(new_v)
        fit = fitness(perms, vars_)
        history.append(min(history[-1], float(fit.min())))
    i = int(np.argmin(fit))
    seq = np.r_[P.fixed, perms[i]]
    if not return_info:
        return seq, vars_[i][seq], history
    hit = deadline is not None and deadline.hit
    info = {"iterations": len(history) - 1, "stopped_by": "time_limit" if hit else "iterations"}
    return seq, vars_[i][seq], history, info
