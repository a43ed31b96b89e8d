"""The paper's ant colony for TTOI (reference §2, Steps 1-6), reproduced faithfully.

* one ant per vertex (m = |V|); ant k starts at vertex k and first runs that vertex's edge;
* each ant keeps the paper's individual information: NVV (not visited vertices), VV
  (visited vertices, in order), NVE / VE (not visited / visited edges) and TL;
* from the exit vertex x of its last edge an ant moves to a vertex j of an unvisited edge
  with probability ∝ τ_xj^α · (1/d_xj)^β, then runs that edge to its other end;
* after all ants finished (Step 5), ant-cycle update τ ← (1-ρ)·τ + Σ_k Q/TL_k on the
  transitions ant k used (symmetric, including the closing move);
* defaults α = 1, β = 5, ρ = 0.5, Q = 100, N_max = 100 as in the paper; τ0 = 1 (the paper
  does not state it); TL is in the cost's unit (metres in the library).  N_max is the
  (deterministic) budget; an optional ``deadline`` is only a wall-clock safety cap.

All ants step in lock-step, vectorised with numpy; the lists are boolean / index arrays
with one row per ant.  With a patch raster that may be entered at any corner, each corner
is a vertex: entering at a corner fixes the variant and hence the exit corner.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stack.ttoi.solvers.common import Deadline, Problem


class AntLists:
    """Per-ant individual information (rows = ants), exactly the paper's lists."""

    def __init__(self, A: int, m: int, n: int):
        self.NVV = np.ones((A, m), bool)  # not visited vertices
        self.VV = np.full((A, m), -1, np.int64)  # visited vertices, in visiting order
        self.NVE = np.ones((A, n), bool)  # not visited edges
        self.VE = np.full((A, n), -1, np.int64)  # visited edges, in visiting order
        self.TL = np.zeros(A)  # tour length
        self.n_vv = np.zeros(A, np.int64)
        self.chosen = np.empty((A, n), np.int64)  # entry vertex of each step
        self._ants = np.arange(A)

    def run_edge(self, step: int, j: np.ndarray, g: dict) -> np.ndarray:
        """Every ant enters its edge at vertex j[ant] and runs it; returns exit vertices."""
        ants = self._ants
        k = g["vseg"][j]
        ex = g["v_exit"][j]
        self.chosen[:, step] = j
        self.NVE[ants, k] = False
        self.VE[ants, step] = k
        verts = g["vert_mask"][k]  # (A, m): every vertex of edge k leaves NVV
        self.VV[ants, self.n_vv] = j
        self.n_vv += 1
        other = ex != j
        self.VV[ants[other], self.n_vv[other]] = ex[other]
        self.n_vv += other
        rest = verts & self.NVV  # unused corners of a raster: visited too, after the exit
        rest[ants, j] = False
        rest[ants, ex] = False
        cnt = rest.sum(1)
        if cnt.any():
            r_ant, r_v = np.nonzero(rest)
            offs = np.arange(len(r_ant)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
            self.VV[r_ant, self.n_vv[r_ant] + offs] = r_v
            self.n_vv += cnt
        self.NVV[verts] = False
        self.TL += g["seg_len"][j]
        return ex


@dataclass
class PaperACOResult:
    seq: np.ndarray
    var: np.ndarray
    length: float
    best_per_iteration: np.ndarray  # best-so-far TL after each iteration (paper Fig. 3)
    iteration_best: np.ndarray  # best TL found within each iteration
    iteration_mean: np.ndarray
    ants: AntLists
    # "iterations" after n_max iterations, "time_limit" if the deadline cut them short
    stopped_by: str = "iterations"


def paper_aco(
    P: Problem,
    *,
    seed: int = 0,
    alpha: float = 1.0,
    beta: float = 5.0,
    rho: float = 0.5,
    Q: float = 100.0,
    n_max: int = 100,
    tau0: float = 1.0,
    deadline: Deadline | None = None,
) -> PaperACOResult:
    rng = np.random.default_rng(seed)
    n = P.n
    # vertices = distinct entry vertices over all valid variants
    vseg, vvar, vnode, seen = [], [], [], set()
    for k in range(n):
        for v in range(int(P.nvar[k])):
            node = int(P.ent[k, v])
            if node not in seen:
                seen.add(node)
                vseg.append(k)
                vvar.append(v)
                vnode.append(node)
    vseg, vvar, vnode = np.array(vseg), np.array(vvar), np.array(vnode)
    m = len(vnode)
    node_to_v = np.full(P.C.shape[0], -1, np.int64)
    node_to_v[vnode] = np.arange(m)
    v_exit = node_to_v[P.ext[vseg, vvar]]  # vertex where an ant leaves after entering at v
    seg_vertices = [np.flatnonzero(vseg == k) for k in range(n)]
    vert_mask = np.zeros((n, m), bool)
    for k in range(n):
        vert_mask[k, seg_vertices[k]] = True
    D = P.C[np.ix_(vnode, vnode)]
    scale = float(D[D > 0].mean()) if np.any(D > 0) else 1.0
    eta_b = (scale / np.maximum(D, 1e-9 * scale)) ** beta
    seg_len = P.L[vseg, vvar]
    g = {"vseg": vseg, "v_exit": v_exit, "vert_mask": vert_mask, "seg_len": seg_len}
    tau = np.full((m, m), float(tau0))
    A = m  # one ant per vertex
    ants = np.arange(A)
    best = (np.inf, None)
    hist_best, hist_iter, hist_mean = [], [], []
    lists = None
    for _ in range(n_max):
        if hist_best and deadline is not None and deadline.over():
            break
        # Step 1/6: (re)initialise the individual information
        lists = AntLists(A, m, n)
        start = ants.copy()
        cur = lists.run_edge(0, start, g)
        # Steps 3-4: every ant moves until all edges are visited
        for step in range(1, n):
            NVV = lists.NVV
            w = tau[cur] ** alpha * eta_b[cur] * NVV
            tot = w.sum(1)
            zero = tot <= 0
            if zero.any():  # numerical underflow: uniform over allowed
                w[zero] = NVV[zero]
                tot[zero] = w[zero].sum(1)
            r = rng.random(A) * tot
            j = np.minimum((np.cumsum(w, axis=1) < r[:, None]).sum(1), m - 1)
            j = np.where(NVV[ants, j], j, np.argmax(NVV, axis=1))  # guard round-off
            lists.TL += D[cur, j]
            cur = lists.run_edge(step, j, g)
        lists.TL += D[cur, start]  # close the tour
        TL, chosen = lists.TL, lists.chosen
        # Step 5: pheromone update (ant-cycle model)
        frm = v_exit[chosen]
        to = np.c_[chosen[:, 1:], start[:, None]]
        delta = np.zeros((m, m))
        np.add.at(delta, (frm.ravel(), to.ravel()), np.repeat(Q / np.maximum(TL, 1e-300), n))
        tau = (1.0 - rho) * tau + delta + delta.T
        i = int(np.argmin(TL))
        if TL[i] < best[0]:
            best = (float(TL[i]), chosen[i].copy())
        hist_best.append(best[0])
        hist_iter.append(float(TL[i]))
        hist_mean.append(float(TL.mean()))
    seq, var = vseg[best[1]], vvar[best[1]]
    return PaperACOResult(
        seq,
        var,
        best[0],
        np.array(hist_best),
        np.array(hist_iter),
        np.array(hist_mean),
        lists,
        "time_limit" if deadline is not None and deadline.hit else "iterations",
    )
