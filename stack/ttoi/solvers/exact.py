"""Exact TTOI by dynamic programming over subsets with variant (Held-Karp style).

State (S, k, v): shortest path that starts at the fixed segment, runs every segment of
S once and ends having run k in variant v.  O(2^m · m² · V²) time for m free segments,
so it proves optimality at the paper's patch level (5 patches: well under a millisecond
of DP work) and stays practical up to ``MAX_SEGMENTS``.
"""

from __future__ import annotations

import numpy as np

from stack.errors import ConfigError
from stack.ttoi.solvers.common import Problem

MAX_SEGMENTS = 15  # free segments (home not counted); 2^15 states x 15 x 4 is ~2M


def solve_exact(P: Problem) -> tuple[np.ndarray, np.ndarray, float]:
    """Provably optimal closed tour; returns (seq, var, length)."""
    free = np.array([k for k in range(P.n) if k != P.fixed], np.int64)
    m, V = len(free), P.V
    if m > MAX_SEGMENTS:
        raise ConfigError(
            f"exact method supports at most {MAX_SEGMENTS} segments"
            f" (got {m}); use --method ils for larger instances"
        )
    valid = np.arange(V)[None, :] < P.nvar[:, None]
    Lf = np.where(valid[free], P.L[free], np.inf)  # (m, V)
    # T[j, u, k, v]: after free j in u, go to free k in v and run it
    T = P.C[P.ext[free][:, :, None, None], P.ent[free][None, None, :, :]] + Lf[None, None]
    best = (np.inf, None, None)
    for v0 in range(int(P.nvar[P.fixed])):
        s_exit, s_entry = P.ext[P.fixed, v0], P.ent[P.fixed, v0]
        start = P.L[P.fixed, v0]
        if m == 0:
            cand = start + P.C[s_exit, s_entry]
            if cand < best[0]:
                best = (cand, np.array([P.fixed]), np.array([v0]))
            continue
        dp = np.full((1 << m, m, V), np.inf)
        par = np.full((1 << m, m, V), -1, np.int64)  # argmin over (j, u) flattened
        for k in range(m):
            dp[1 << k, k] = start + P.C[s_exit, P.ent[free[k]]] + Lf[k]
        bits = [np.flatnonzero((mask >> np.arange(m)) & 1) for mask in range(1 << m)]
        Tk = np.moveaxis(T, 2, 0)  # (k, j, u, v)
        for mask in range(1, 1 << m):
            ks = bits[mask]
            if len(ks) < 2:
                continue
            prev = dp[mask ^ (1 << ks)]  # (|ks|, m, V); inf for j not in prev
            tot = (prev[:, :, :, None] + Tk[ks]).reshape(len(ks), m * V, V)
            arg = np.argmin(tot, axis=1)
            dp[mask, ks] = np.take_along_axis(tot, arg[:, None, :], axis=1)[:, 0]
            par[mask, ks] = arg
        full = (1 << m) - 1
        close = dp[full] + P.C[P.ext[free], s_entry]
        k, v = divmod(int(np.argmin(close)), V)
        if close[k, v] < best[0]:
            seq, var, mask = [], [], full
            while True:
                seq.append(free[k])
                var.append(v)
                j = par[mask, k, v]
                mask ^= 1 << k
                if j < 0:
                    break
                k, v = divmod(int(j), V)
            best = (float(close.min()), np.r_[P.fixed, seq[::-1]], np.r_[v0, var[::-1]])
    return best[1].astype(np.int64), best[2].astype(np.int64), float(best[0])
