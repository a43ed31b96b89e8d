"""LKH-3 through the optional ``elkai`` package (``pip install spray-stack[bench]``).

The TTOI instance of two-ended segments is a TSP on the 2n end vertices in which every
segment's two ends must be adjacent.  LKH's FIXED_EDGES_SECTION would say that directly,
but elkai 2.0.1 crashes (segfault) on it, so the transform is a cost shift instead: every
edge that is *not* a segment gets +BIG, every segment edge costs 0.  Every Hamiltonian
cycle has the same number of edges, so the optimum keeps all n segment edges whenever BIG
exceeds n times the largest edge weight.  Costs are scaled to integers (LKH's edge
weights are C ints) and written as a FULL_MATRIX (elkai reads no other format).  The
parameter string goes to elkai's own entry point (``_elkai.solve_problem``), which also
takes LKH's MAX_TRIALS, SEED and TIME_LIMIT.  It is the benchmark's independent
reference, not a default: LKH is free for academic / non-commercial use only.
"""

from __future__ import annotations

import io

import numpy as np

from stack.errors import ConfigError, PlanningError, SprayStackError
from stack.ttoi.solvers.common import Problem


def _import_elkai():
    try:
        from elkai import _elkai
    except ImportError as exc:
        raise SprayStackError(
            "lkh method needs the optional package elkai (pip install elkai); "
            "use the default method instead"
        ) from exc
    return _elkai


def lkh_problem(P: Problem) -> tuple[str, np.ndarray, float]:
    """TSPLIB text of the big-M transform, the node -> vertex map and metres per unit."""
    if np.any(P.nvar > 2):
        raise ConfigError("lkh method supports two-ended segments only (no patch corners)")
    nodes = np.unique(np.concatenate([P.ent[:, :2].ravel(), P.ext[:, :2].ravel()]))
    N = len(nodes)
    if N < 3:
        raise ConfigError("lkh method needs at least 3 end vertices")
    seg = P.seg_of[nodes]
    C = P.C[np.ix_(nodes, nodes)]
    n_air = int(np.unique(seg).size)
    unit = (2**31 - 1) / (n_air + 2.0) / 2.0  # BIG + a weight stays a C int
    scale = max(float(C.max()), 1e-12) / unit
    W = np.round(C / scale).astype(np.int64)
    big = int((n_air + 1) * unit)
    D = W + big
    D[seg[:, None] == seg[None, :]] = 0
    np.fill_diagonal(D, 0)
    buf = io.StringIO()
    buf.write(f"TYPE : TSP\nDIMENSION : {N}\nEDGE_WEIGHT_TYPE : EXPLICIT\n")
    buf.write("EDGE_WEIGHT_FORMAT : FULL_MATRIX\nEDGE_WEIGHT_SECTION\n")
    for i in range(N):
        buf.write(" ".join(map(str, D[i].tolist())))
        buf.write("\n")
    buf.write("EOF\n")
    return buf.getvalue(), nodes, scale


def solve_lkh(
    P: Problem,
    runs: int = 10,
    max_trials: int | None = None,
    lkh_seed: int = 1,
    lkh_time_limit: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """LKH-3 on the transform: ``runs`` independent runs of ``max_trials`` trials each
    (LKH's default: the number of nodes); ``lkh_time_limit`` (s) caps the whole search."""
    _elkai = _import_elkai()
    problem, nodes, _ = lkh_problem(P)
    # PRECISION = 1: LKH multiplies every weight by it internally, which must stay a C int
    params = f"RUNS = {int(runs)}\nPROBLEM_FILE = :stdin:\nSEED = {int(lkh_seed)}\nPRECISION = 1\n"
    if max_trials is not None:
        params += f"MAX_TRIALS = {int(max_trials)}\n"
    if lkh_time_limit is not None:
        params += f"TIME_LIMIT = {float(lkh_time_limit)}\n"
    cycle = [int(nodes[i - 1]) for i in _elkai.solve_problem(params, problem)]
    return _decode(P, cycle)


def _decode(P: Problem, cycle: list[int]) -> tuple[np.ndarray, np.ndarray]:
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
