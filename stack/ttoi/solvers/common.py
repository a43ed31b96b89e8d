"""What every solver shares: the compiled problem, tour evaluation, and local search.

A solution is a pair of arrays ``seq`` (segment per position) and ``var`` (its variant).
Position 0 always holds ``Problem.fixed`` - the home pseudo-segment if there is a home,
else segment 0 - so a closed tour has one canonical rotation.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from stack.ttoi.graph import Instance, Tour, Visit


@dataclass
class Problem:
    """Dense arrays the solvers work on (home, if any, is the last pseudo-segment)."""

    C: np.ndarray  # (M, M) transition cost between vertices
    ent: np.ndarray  # (n, V) entry vertex per segment and variant
    ext: np.ndarray  # (n, V) exit vertex
    L: np.ndarray  # (n, V) internal length
    nvar: np.ndarray  # (n,) number of distinct variants
    seg_of: np.ndarray  # (M,) vertex -> segment (-1 if unused)
    fixed: int  # segment pinned at position 0
    n_real: int  # segments of the instance (excludes home)

    @classmethod
    def build(cls, inst: Instance, C: np.ndarray) -> Problem:
        ent, ext, L, nvar = inst.entry, inst.exit, inst.length, inst.nvariants
        V = max(int(nvar.max()), 2)
        ent, ext, L = ent[:, :V], ext[:, :V], L[:, :V]
        seg_of = inst.segment_of.copy()
        n = inst.n_segments
        fixed = 0
        if inst.home is not None:
            h = inst.home
            ent = np.vstack([ent, np.full((1, V), h)])
            ext = np.vstack([ext, np.full((1, V), h)])
            L = np.vstack([L, np.zeros((1, V))])
            nvar = np.append(nvar, 1)
            seg_of[h] = n
            fixed = n
        return cls(np.asarray(C, float), ent, ext, L, nvar, seg_of, fixed, n)

    @property
    def n(self) -> int:
        return int(self.ent.shape[0])

    @property
    def V(self) -> int:
        return int(self.ent.shape[1])

    def cost(self, seq: np.ndarray, var: np.ndarray) -> float:
        a, b = self.ent[seq, var], self.ext[seq, var]
        return float(self.L[seq, var].sum() + self.C[b, np.roll(a, -1)].sum())

    def costs(self, seqs: np.ndarray, vars_: np.ndarray) -> np.ndarray:
        """Vectorised cost of a population (P, n)."""
        a, b = self.ent[seqs, vars_], self.ext[seqs, vars_]
        return self.L[seqs, vars_].sum(1) + self.C[b, np.roll(a, -1, axis=1)].sum(1)

    def canonical(self, seq: np.ndarray, var: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rotate so the fixed segment is first; variants reduced modulo nvar."""
        seq, var = np.asarray(seq, np.int64), np.asarray(var, np.int64)
        r = int(np.flatnonzero(seq == self.fixed)[0])
        seq, var = np.roll(seq, -r), np.roll(var, -r)
        return seq, var % self.nvar[seq]

    def tour(
        self,
        seq,
        var,
        method: str,
        seconds: float,
        history=None,
        *,
        stopped_by: str = "complete",
        iterations: int | None = None,
    ) -> Tour:
        seq, var = self.canonical(seq, var)
        a, b = self.ent[seq, var], self.ext[seq, var]
        trans = float(self.C[b, np.roll(a, -1)].sum())
        seg = float(self.L[seq, var].sum())
        visits = tuple(
            Visit(int(k), bool(v & 1), bool(v & 2))
            for k, v in zip(seq, var, strict=True)
            if k < self.n_real
        )
        hist = None if history is None else np.asarray(history, float)
        return Tour(visits, trans, seg, method, seconds, hist, stopped_by, iterations)


def check_solution(P: Problem, seq, var) -> None:
    """Assert a solution visits every segment once with a valid variant (for tests/debug)."""
    seq, var = np.asarray(seq), np.asarray(var)
    assert sorted(seq.tolist()) == list(range(P.n)), "not a permutation of the segments"
    assert np.all((var >= 0) & (var < P.V)), "variant out of range"


#: why an iterative solver ended (``Tour.stopped_by``); all but "time_limit" are reproducible
STOP_REASONS = ("iterations", "stall", "complete", "time_limit")


class Deadline:
    """Wall-clock safety cap; ``None`` means unlimited.

    The solvers' search budgets are iteration counts, so that a seed gives the same tour
    on any machine; this cap only stops a search that runs far longer than expected.
    Solvers call :meth:`over` only where a True answer cuts work short, so ``hit`` tells
    afterwards whether the cap changed the result.
    """

    def __init__(self, seconds: float | None):
        self.t0 = time.perf_counter()
        self.end = None if seconds is None else self.t0 + float(seconds)
        self.hit = False

    def over(self) -> bool:
        if not self.hit and self.end is not None and time.perf_counter() >= self.end:
            self.hit = True
        return self.hit

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0


def neighbour_lists(P: Problem, k: int = 10) -> np.ndarray:
    """For each vertex, the k cheapest vertices of *other* segments (by C)."""
    M = P.C.shape[0]
    used = P.seg_of >= 0
    k = int(min(k, max(int(used.sum()) - 2, 1)))
    D = P.C.copy()
    same = P.seg_of[:, None] == P.seg_of[None, :]
    D[same | ~used[None, :]] = np.inf
    nb = np.argpartition(D, k - 1, axis=1)[:, :k] if k < M else np.argsort(D, axis=1)[:, :k]
    row = np.arange(M)[:, None]
    order = np.argsort(D[row, nb], axis=1)
    nb = nb[row, order]
    return np.where(np.isfinite(D[row, nb]), nb, row)  # pad with self (harmless)


class LocalSearch:
    """2-opt (segment-block reversal = direction flips), Or-opt (move 1-3 segments, either
    direction, any variant for single segments) and in-place variant change, driven by a
    queue of dirty segments and neighbour lists.  Assumes a symmetric C.
    """

    def __init__(self, P: Problem, nb: np.ndarray | None = None, k: int = 10):
        self.P = P
        self.nb = neighbour_lists(P, k) if nb is None else nb
        self.eps = 1e-12 * max(float(P.C.max()), 1.0)
        self.var_nodes = [
            np.unique(np.concatenate([P.ent[s, : P.nvar[s]], P.ext[s, : P.nvar[s]]]))
            for s in range(P.n)
        ]

    # -- state -----------------------------------------------------------------------
    def load(self, seq, var) -> None:
        P = self.P
        self.seq, self.var = P.canonical(seq, var)
        self.seq, self.var = self.seq.copy(), self.var.copy()
        self._derive()

    def _derive(self) -> None:
        P = self.P
        self.a = P.ent[self.seq, self.var]
        self.b = P.ext[self.seq, self.var]
        self.pos = np.empty(P.n, np.int64)
        self.pos[self.seq] = np.arange(P.n)

    def cost(self) -> float:
        return self.P.cost(self.seq, self.var)

    # -- moves -----------------------------------------------------------------------
    def _cand_edges(self, nodes: np.ndarray) -> np.ndarray:
        """Edges (tail positions) touching the segments that own ``nodes``' neighbours."""
        p = self.pos[self.P.seg_of[self.nb[nodes].ravel()]]
        return np.concatenate([p - 1, p]) % self.P.n

    def try_two_opt(self, i: int) -> list[int] | None:
        C, a, b, n = self.P.C, self.a, self.b, self.P.n
        i1 = (i + 1) % n
        js = self._cand_edges(np.array([b[i], a[i1]]))
        js = js[js != i]
        if js.size == 0:
            return None
        lo, hi = np.minimum(i, js), np.maximum(i, js)
        hi1 = (hi + 1) % n
        d = C[b[lo], b[hi]] + C[a[lo + 1], a[hi1]] - C[b[lo], a[lo + 1]] - C[b[hi], a[hi1]]
        m = int(np.argmin(d))
        if d[m] >= -self.eps:
            return None
        lo, hi = int(lo[m]), int(hi[m])
        self._reverse(lo + 1, hi)
        return [lo, lo + 1, hi, (hi + 1) % n]

    def _reverse(self, s: int, e: int) -> None:
        blk = slice(s, e + 1)
        self.seq[blk] = self.seq[blk][::-1]
        self.var[blk] = self.var[blk][::-1] ^ 1
        a_old = self.a[blk].copy()
        self.a[blk] = self.b[blk][::-1]
        self.b[blk] = a_old[::-1]
        self.var[blk] %= self.P.nvar[self.seq[blk]]
        self.pos[self.seq[blk]] = np.arange(s, e + 1)

    def try_variant(self, p: int) -> list[int] | None:
        P, a, b, n = self.P, self.a, self.b, self.P.n
        k = self.seq[p]
        nv = int(P.nvar[k])
        if nv < 2:
            return None
        bp, an = b[p - 1], a[(p + 1) % n]
        vs = np.arange(nv)
        new = P.C[bp, P.ent[k, vs]] + P.C[P.ext[k, vs], an] + P.L[k, vs]
        old = P.C[bp, a[p]] + P.C[b[p], an] + P.L[k, self.var[p]]
        m = int(np.argmin(new))
        if new[m] - old >= -self.eps:
            return None
        self.var[p] = m
        self.a[p], self.b[p] = P.ent[k, m], P.ext[k, m]
        return [(p - 1) % n, p, (p + 1) % n]

    def try_or_opt(self, s: int, length: int) -> list[int] | None:
        P, C, a, b, n = self.P, self.P.C, self.a, self.b, self.P.n
        e = s + length - 1
        if s < 1 or e > n - 1 or n - length < 2:
            return None
        e1 = (e + 1) % n
        gain = C[b[s - 1], a[s]] + C[b[e], a[e1]] - C[b[s - 1], a[e1]]
        if length == 1:
            nodes = self.var_nodes[self.seq[s]]
        else:
            nodes = np.array([a[s], b[e]])
        js = self._cand_edges(nodes)
        js = js[(js < s - 1) | (js > e)]
        if js.size == 0:
            return None
        bj, aj = b[js], a[(js + 1) % n]
        base = C[bj, aj]
        if length == 1:
            k = self.seq[s]
            vs = np.arange(int(P.nvar[k]))
            ins = (
                C[bj[:, None], P.ent[k, vs][None]]
                + C[P.ext[k, vs][None], aj[:, None]]
                + (P.L[k, vs] - P.L[k, self.var[s]])[None]
            )
        else:  # forward / reversed block
            ins = np.stack([C[bj, a[s]] + C[b[e], aj], C[bj, b[e]] + C[a[s], aj]], axis=1)
        d = ins - base[:, None] - gain
        m = int(np.argmin(d))
        jm, vm = divmod(m, d.shape[1])
        if d[jm, vm] >= -self.eps:
            return None
        j = int(js[jm])
        before = self.seq[s - 1]
        blk_seq, blk_var = self.seq[s : e + 1].copy(), self.var[s : e + 1].copy()
        if length == 1:
            blk_var[0] = vm
        elif vm == 1:
            blk_seq, blk_var = blk_seq[::-1], (blk_var[::-1] ^ 1) % P.nvar[blk_seq[::-1]]
        rest = np.r_[0:s, e + 1 : n]
        cut = int(np.searchsorted(rest, j)) + 1  # insert after position j
        self.seq = np.concatenate([self.seq[rest[:cut]], blk_seq, self.seq[rest[cut:]]])
        self.var = np.concatenate([self.var[rest[:cut]], blk_var, self.var[rest[cut:]]])
        self._derive()
        q = self.pos[blk_seq[0]]
        r = self.pos[before]
        touched = [q - 1, q, q + len(blk_seq) - 1, q + len(blk_seq), r, r + 1]
        return [t % n for t in touched]

    def try_long_edges(self, n_long: int = 40) -> list[int] | None:
        """Best 2-opt or block move (or-3opt) among the ``n_long`` longest transitions.

        Neighbour lists only see nearby vertices; on rasters those are the adjacent
        strokes, so moves that re-link whole patches (reverse a run of patches, move a
        patch elsewhere, enter it from its other end) are invisible to them.  Those moves
        change only the long jumps between patches: this pass tries all of them.
        """
        C, a, b, n = self.P.C, self.a, self.b, self.P.n
        t = C[b, np.roll(a, -1)]
        k = min(n_long, n)
        E = np.sort(np.argpartition(-t, k - 1)[:k]) if k < n else np.arange(n)
        if len(E) < 2:
            return None
        E1 = (E + 1) % n
        old = t[E]
        # 2-opt: reverse block E[p]+1 .. E[q] (p < q)
        d2 = C[b[E][:, None], b[E][None, :]] + C[a[E1][:, None], a[E1][None, :]]
        d2 = d2 - old[:, None] - old[None, :]
        d2[np.tril_indices(len(E))] = np.inf
        best2 = float(d2.min())
        # block move: block E[p]+1..E[q], inserted after edge E[r] (r outside [p, q])
        bp, aq1 = b[E][:, None, None], a[E1][None, :, None]
        br, ar1 = b[E][None, None, :], a[E1][None, None, :]
        ap1, bq = a[E1][:, None, None], b[E][None, :, None]
        gap = C[bp, aq1]
        fwd = gap + C[br, ap1] + C[bq, ar1]
        rev = gap + C[br, bq] + C[ap1, ar1]
        base = old[:, None, None] + old[None, :, None] + old[None, None, :]
        d3 = np.minimum(fwd, rev) - base
        ip, iq, ir = np.meshgrid(*(np.arange(len(E)),) * 3, indexing="ij")
        bad = (ip >= iq) | ((ir >= ip) & (ir <= iq))
        d3[bad] = np.inf
        best3 = float(d3.min())
        if min(best2, best3) >= -self.eps:
            return None
        if best2 <= best3:
            p, q = np.unravel_index(int(np.argmin(d2)), d2.shape)
            lo, hi = int(E[p]), int(E[q])
            self._reverse(lo + 1, hi)
            return [lo, lo + 1, hi, (hi + 1) % n]
        p, q, r = np.unravel_index(int(np.argmin(d3)), d3.shape)
        reverse = rev[p, q, r] < fwd[p, q, r]
        lo, hi, j = int(E[p]), int(E[q]), int(E[r])
        blk_seq, blk_var = self.seq[lo + 1 : hi + 1].copy(), self.var[lo + 1 : hi + 1].copy()
        if reverse:
            blk_seq = blk_seq[::-1]
            blk_var = (blk_var[::-1] ^ 1) % self.P.nvar[blk_seq]
        before = self.seq[lo]
        rest = np.r_[0 : lo + 1, hi + 1 : n]
        cut = int(np.searchsorted(rest, j)) + 1
        self.seq = np.concatenate([self.seq[rest[:cut]], blk_seq, self.seq[rest[cut:]]])
        self.var = np.concatenate([self.var[rest[:cut]], blk_var, self.var[rest[cut:]]])
        self._derive()
        q0, rr = int(self.pos[blk_seq[0]]), int(self.pos[before])
        return [t % n for t in (q0 - 1, q0, q0 + len(blk_seq) - 1, q0 + len(blk_seq), rr, rr + 1)]

    # -- driver ----------------------------------------------------------------------
    def optimise(self, dirty=None, deadline: Deadline | None = None, n_long: int = 40) -> float:
        """Neighbour-list descent, then long-edge moves, until neither improves."""
        c = self.run(dirty, deadline)
        while self.P.n >= 4 and not (deadline is not None and deadline.over()):
            moved = self.try_long_edges(n_long)
            if moved is None:
                break
            touched = {int(self.seq[t % self.P.n]) for m in moved for t in (m, m + 1)}
            c = self.run(sorted(touched), deadline)
        return c

    def run(self, dirty=None, deadline: Deadline | None = None) -> float:
        """Descend to a local optimum; only segments in ``dirty`` (default all) start awake."""
        P, n = self.P, self.P.n
        if n < 3:
            for p in range(n):
                self.try_variant(p)
            return self.cost()
        queue = deque(range(n) if dirty is None else dirty)
        awake = np.zeros(n, bool)
        awake[list(queue)] = True
        steps = 0
        while queue:
            k = queue.popleft()
            awake[k] = False
            steps += 1
            if deadline is not None and steps % 64 == 0 and deadline.over():
                break
            p = int(self.pos[k])
            moved = self.try_variant(p)
            if moved is None:
                moved = self.try_two_opt((p - 1) % n) or self.try_two_opt(p)
            for length in (1, 2, 3):
                if moved is not None:
                    break
                moved = self.try_or_opt(p, length)
            if moved is None:
                continue
            for t in [*moved, self.pos[k]]:
                for kk in (self.seq[t % n], self.seq[(t + 1) % n]):
                    if not awake[kk]:
                        awake[kk] = True
                        queue.append(kk)
        del P
        return self.cost()
