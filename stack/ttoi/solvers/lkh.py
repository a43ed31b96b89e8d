"""Optional strong reference: LKH-3 through the ``elkai`` package (not a dependency).

The TTOI instance of two-ended segments is a TSP on the 2n end vertices in which every
segment's two ends must be adjacent.  We force that with a cost transform instead of
LKH's fixed edges (elkai's in-memory path is known to crash with those): every edge that
is *not* a segment gets +BIG, every segment edge costs 0.  Every Hamiltonian cycle has the
same number of edges, so the optimum keeps all n segment edges whenever BIG exceeds the
largest possible gain.  Costs are scaled to integers (LKH's edge weights are C ints).
Note LKH's licence: free for academic / non-commercial use only.
"""

from __future__ import annotations

import numpy as np

from stack.errors import ConfigError, PlanningError, SprayStackError
from stack.ttoi.solvers.common import Problem


def _import_elkai():
    try:
        import elkai
    except ImportError as exc:
        raise SprayStackError(
            "lkh method needs the optional package elkai (pip install elkai); "
            "use --method aco instead"
        ) from exc
    return elkai


def solve_lkh(P: Problem, runs: int = 10) -> tuple[np.ndarray, np.ndarray]:
    elkai = _import_elkai()
    if np.any(P.nvar > 2):
        raise ConfigError("lkh method supports two-ended segments only (no patch corners)")
    nodes = np.unique(np.concatenate([P.ent[:, :2].ravel(), P.ext[:, :2].ravel()]))
    index = {int(v): i for i, v in enumerate(nodes)}
    N = len(nodes)
    seg = P.seg_of[nodes]
    C = P.C[np.ix_(nodes, nodes)]
    unit = min(1e6, (2**31 - 1) / (2.0 * N + 2.0) / 2.0)
    W = np.round(C / max(float(C.max()), 1e-12) * unit).astype(np.int64)
    big = int(N * unit + 1)
    D = W + big
    same = (seg[:, None] == seg[None, :]) & (P.nvar[seg][:, None] == 2)
    D[same] = 0
    np.fill_diagonal(D, 0)
    cycle = list(elkai.DistanceMatrix(D.tolist()).solve_tsp(runs=runs))[:-1]
    return _decode(P, [int(nodes[i]) for i in cycle], index)


def _decode(P: Problem, cycle: list[int], index) -> tuple[np.ndarray, np.ndarray]:
    """Turn a vertex cycle in which segment ends are adjacent into (seq, var)."""
    segs = [int(P.seg_of[v]) for v in cycle]
    n_nodes = len(cycle)
    # rotate so a segment starts at position 0: a node whose predecessor is another segment
    r = next(i for i in range(n_nodes) if segs[i - 1] != segs[i] or P.nvar[segs[i]] == 1)
    cycle, segs = cycle[r:] + cycle[:r], segs[r:] + segs[:r]
    seq, var, i = [], [], 0
    while i < n_nodes:
        k = segs[i]
        if P.nvar[k] == 1:
            seq.append(k)
            var.append(0)
            i += 1
            continue
        if i + 1 >= n_nodes or segs[i + 1] != k:
            raise PlanningError("LKH tour broke a segment apart (increase runs)")
        seq.append(k)
        var.append(0 if cycle[i] == P.ent[k, 0] else 1)
        i += 2
    return np.array(seq, np.int64), np.array(var, np.int64)
