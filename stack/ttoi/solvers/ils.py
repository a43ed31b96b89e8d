"""The default: iterated local search with Lin-Kernighan chains, compiled with numba.

Why this and not the ant colony: on multi-patch parts the tour is decided by the order of
the patches and the corner each is entered at, i.e. by moves that re-link a few long
jumps far apart in the tour.  A colony rebuilding windows of the tour rarely finds them;
an iterated local search whose kicks are *spatially* local finds them all the time.

* start: nearest neighbour from the fixed segment;
* local search on the segment sequence (the 2n-vertex tour whose segment edges are never
  removed), from a queue of dirty segments (don't-look bits):

  - in-place variant change (a patch raster entered at another corner);
  - **Lin-Kernighan chains** from both ends of the segment (issue 22): remove its air
    edge, add an edge from the free end to a candidate, remove that vertex's air edge -
    a 2-opt step, or, when the candidate is its segment's entry, a 3-opt step that flips
    the segment first - as long as the open path stays shorter than the tour; 3
    alternatives at the first level, then the best look-ahead, up to 6 steps, 5
    candidates per vertex.  The steps stay pending (positions mapped through a short
    list of reversals) until a chain closes shorter, so a failed chain costs no array
    work.  ``lk_depth=0`` gives the sequential 3-opt of issue 15 instead (used on the
    block level, below);
  - *re-phasing* a run of up to 48 segments (flip each in place, order kept: a
    boustrophedon raster entered at the other corner of the same side - every 2-/3-opt
    path to it is uphill);
  - Or-opt of 1-3 segments in either direction (a single patch raster in any corner);

  candidate lists: the vertices of other segments with the smallest alpha-nearness on
  the spanning tree with the segment edges forced in; cyclic array reversals on the
  shorter side;
* kick: a double bridge (segment exchange A B C -> A C B) whose three cuts are mostly
  long air edges near each other in space (a long edge, then the longest edges around
  two of its candidates' positions), else three long edges or a random segment and two
  candidates; then the local search from the six segments next to the cuts; the result
  is kept if it is at most ``accept`` x the median candidate distance longer than the
  best tour (threshold acceptance), else the touched range is restored (no full copies);
* **block steps** (issue 22): the kicks are spent in ``rounds``; between rounds the best
  tour is cut at its m longest air edges (m = n/8, n/4, n/16 in turn, at most 256) and
  the order and corner of the blocks is searched as a problem of its own (each block a
  segment with a raster's four variants: :func:`block_problem`) - the patch-level moves
  that single kicks find only by luck; the result is polished from the block ends and
  kept if shorter;
* **two merged searches** (issue 22, from 1000 segments on): the rounds' kicks are split
  between two searches from the same first descent; every two rounds and before the last
  the two best tours are merged - the air edges both have are kept, the runs between
  the edges they disagree on are searched as a block problem (tour merging) - and both go
  on from the merged tour.  Two local optima disagree in independent places, each found
  some of them well; on the multi-patch families at 2000 strokes this is what fixes the
  patch order, which one search of the same CPU often leaves with extra long jumps;
* **short searches from several starts** (issue 22, below 1000 segments, one search
  after them): 4 short searches (together 45 % of the default kicks) from the
  nearest-neighbour tours that begin at the fixed segment and at three random ones,
  merged as above, and the search goes on from the merged tour.  Which basin a search
  ends in is decided early, by its start (one 500-stroke instance: +0.2 ... +1.8 % above
  LKH over six starts at the same CPU); the merge keeps what each start got right;
* ``kicks`` (default :func:`default_kicks`) is a count, the random numbers come from
  numba's own generator seeded with ``seed`` (and the round): the same seed gives the
  same tour on any machine and under any load.  Opt-in ``cpu_target`` (seconds) sets the
  count from what the first two rounds cost instead (:func:`default_cpu_target`); the
  count it chose replays the tour.

The compiled kernels are cached on disk (numba ``cache=True``); the first call in a fresh
environment compiles them (~30 s on the 2-core reference machine), later processes load
them in well under a second.
"""

# numba-compiled code draws from numba's own seeded generator through the legacy np.random API
# ruff: noqa: NPY002

from __future__ import annotations

import time

import numpy as np
from numba import njit

from stack.errors import ConfigError
from stack.ttoi.solvers.common import Deadline, Problem


def default_kicks(n_segments: int) -> int:
    """Kick budget used when the caller gives none: 20 n, at least 1000, at most
    3500 + 1.75 n and 40 000 (2000 at 100 segments, 4375 at 500, 7000 at 2000).

    About 0.8-1.7 s of CPU at 500 strokes and 2.3-4.4 s at 2000 on the 2-core reference
    machine (``time.process_time``, one core; docs/ttoi.md has the quality per instance
    family).  A kick costs more as the tour grows, hence less than linear above ~200.
    """
    n = max(int(n_segments), 0)
    return int(min(40_000, 3500 + round(1.75 * n), max(1000, 20 * n)))


def default_cpu_target(n_segments: int) -> float:
    """CPU seconds ``cpu_target=True`` aims at: 3.3 ms per segment, at most 0.8 s + 1.75 ms
    per segment (0.33 s at 100 segments, 1.65 s at 500, 4.3 s at 2000: the issue-22 goals,
    2 s at ~500 and 5 s at ~2000, less what the count fixed after two rounds overshoots by
    on some instances: up to 14 % at 500, 7 % at 2000)."""
    n = max(int(n_segments), 1)
    return min(0.0033 * n, 0.8 + 0.00175 * n)


def even_split(total: int, k: int) -> list[int]:
    """``total`` in ``k`` whole shares that differ by at most one, the larger first."""
    return [total // k + (1 if i < total % k else 0) for i in range(k)]


def round_shares(kicks: int, rounds: int, first: int, n_first: int = 2) -> list[int]:
    """The kicks of each round: ``first`` in each of the first ``n_first`` rounds (as far
    as ``kicks`` goes), the rest spread evenly over the others.  A function of the counts
    only, so a run that chose its kicks from a CPU target is replayed exactly by passing
    that count."""
    kicks, n_first = int(kicks), min(int(n_first), rounds - 1)
    if n_first <= 0:
        return [kicks]
    head = []
    for _ in range(n_first):
        head.append(min(int(first), kicks - sum(head)))
    rest, k = kicks - sum(head), rounds - n_first
    return head + even_split(rest, k)


@njit(cache=True)
def _neighbours(C, seg_of, k):
    """For each vertex, the k cheapest vertices of other segments (self-padded)."""
    M = C.shape[0]
    out = np.empty((M, k), np.int64)
    bd = np.empty(k)
    for i in range(M):
        for t in range(k):
            bd[t] = np.inf
            out[i, t] = i
        if seg_of[i] < 0:
            continue
        for j in range(M):
            if seg_of[j] < 0 or seg_of[j] == seg_of[i]:
                continue
            c = C[i, j]
            if c < bd[k - 1]:
                t = k - 1
                while t > 0 and bd[t - 1] > c:
                    bd[t] = bd[t - 1]
                    out[i, t] = out[i, t - 1]
                    t -= 1
                bd[t] = c
                out[i, t] = j
    return out


@njit(cache=True)
def _mst(C, seg_of, pi):
    """Prim's minimum spanning tree over the used vertices on C[i, j] + pi[i] + pi[j], with
    every segment's own edges at 0 (they are in every tour: the forced edges of the 2n-node
    transform).  Returns (parent, order, weight-to-parent, vertex list); order is Prim's."""
    verts = np.flatnonzero(seg_of >= 0)
    M = verts.shape[0]
    parent = np.full(M, -1, np.int64)
    order = np.empty(M, np.int64)
    wpar = np.zeros(M)
    key = np.full(M, np.inf)
    done = np.zeros(M, np.bool_)
    key[0] = 0.0
    for t in range(M):
        u, best = -1, np.inf
        for i in range(M):
            if not done[i] and key[i] < best:
                best, u = key[i], i
        done[u] = True
        order[t] = u
        wpar[u] = best
        vu = verts[u]
        for i in range(M):
            if done[i]:
                continue
            vi = verts[i]
            c = 0.0 if seg_of[vi] == seg_of[vu] else C[vu, vi] + pi[vu] + pi[vi]
            if c < key[i]:
                key[i] = c
                parent[i] = u
    return parent, order, wpar, verts


@njit(cache=True)
def _alpha_neighbours(C, seg_of, k, pi):
    """For each vertex, the k vertices of other segments with the smallest alpha-nearness
    (Helsgaun): alpha(i, j) = c(i, j) - the largest edge on the spanning-tree path i..j, the
    cost increase of the cheapest spanning tree forced to contain (i, j).  Unlike plain
    nearest neighbours it keeps the few edges that link one patch raster to the next."""
    parent, order, wpar, verts = _mst(C, seg_of, pi)
    M = verts.shape[0]
    out = np.empty((C.shape[0], k), np.int64)
    for i in range(C.shape[0]):
        for t in range(k):
            out[i, t] = i
    beta = np.empty(M)
    mark = np.full(M, -1, np.int64)
    ba = np.empty(k)
    bc = np.empty(k)
    for i in range(M):
        vi = verts[i]
        # beta[j]: largest edge on the tree path from i to j
        beta[i] = -np.inf
        mark[i] = i
        j = i
        while parent[j] >= 0:
            pj = parent[j]
            beta[pj] = max(beta[j], wpar[j])
            mark[pj] = i
            j = pj
        for t in range(k):
            ba[t] = np.inf
            bc[t] = np.inf
        for o in range(M):
            j = order[o]
            if mark[j] != i:
                beta[j] = max(beta[parent[j]], wpar[j])
            vj = verts[j]
            if seg_of[vj] == seg_of[vi]:
                continue
            c = C[vi, vj] + pi[vi] + pi[vj]
            al = c - beta[j]
            if al < ba[k - 1] or (al == ba[k - 1] and c < bc[k - 1]):
                t = k - 1
                while t > 0 and (ba[t - 1] > al or (ba[t - 1] == al and bc[t - 1] > c)):
                    ba[t] = ba[t - 1]
                    bc[t] = bc[t - 1]
                    out[vi, t] = out[vi, t - 1]
                    t -= 1
                ba[t] = al
                bc[t] = c
                out[vi, t] = vj
    return out


@njit(cache=True)
def _greedy(C, ent, ext, L, nvar, fixed):
    n, V = ent.shape
    seq = np.empty(n, np.int64)
    var = np.zeros(n, np.int64)
    used = np.zeros(n, np.bool_)
    Lmin = np.empty(n)
    for k in range(n):
        Lmin[k] = L[k, 0]
        for v in range(nvar[k]):
            Lmin[k] = min(Lmin[k], L[k, v])
    seq[0] = fixed
    used[fixed] = True
    cur = ext[fixed, 0]
    for p in range(1, n):
        best, bk, bv = np.inf, -1, 0
        for k in range(n):
            if used[k]:
                continue
            for v in range(nvar[k]):
                c = C[cur, ent[k, v]] + L[k, v] - Lmin[k]
                if c < best:
                    best, bk, bv = c, k, v
        seq[p], var[p] = bk, bv
        used[bk] = True
        cur = ext[bk, bv]
    return seq, var


@njit(cache=True)
def _flip(v, nv):
    """The variant of a segment run backwards (``(v ^ 1) % nv`` without the division)."""
    x = v ^ 1
    return x - nv if x >= nv else x


@njit(cache=True)
def _reverse(seq, var, a, b, pos, nvar, i, j, n, rng_lohi):
    """Reverse the cyclic run of positions i .. j (forward), flipping every segment."""
    m = j - i + 1 if j >= i else j - i + 1 + n
    p, q = i, j
    for _ in range(m // 2):
        sp, vp, ap, bp = seq[p], var[p], a[p], b[p]
        sq = seq[q]
        seq[p], var[p], a[p], b[p] = sq, _flip(var[q], nvar[sq]), b[q], a[q]
        seq[q], var[q], a[q], b[q] = sp, _flip(vp, nvar[sp]), bp, ap
        pos[sq] = p
        pos[sp] = q
        p = p + 1 if p < n - 1 else 0
        q = q - 1 if q > 0 else n - 1
    if m % 2 == 1:
        var[p] = _flip(var[p], nvar[seq[p]])
        a[p], b[p] = b[p], a[p]
    # dirty range for undo
    if i <= j:
        rng_lohi[0] = min(rng_lohi[0], i)
        rng_lohi[1] = max(rng_lohi[1], j)
    else:
        rng_lohi[0] = 0
        rng_lohi[1] = n - 1


@njit(cache=True)
def _reverse_short(seq, var, a, b, pos, nvar, i, j, n, rng_lohi):
    """2-opt execution: reverse i .. j or its complement, whichever is shorter (same cycle)."""
    m = (j - i) % n + 1
    if 2 * m <= n:
        _reverse(seq, var, a, b, pos, nvar, i, j, n, rng_lohi)
    else:
        _reverse(seq, var, a, b, pos, nvar, (j + 1) % n, (i - 1) % n, n, rng_lohi)


@njit(cache=True)
def _move_block(seq, var, a, b, pos, nvar, s, e, j, forward, n, rng_lohi):
    """Move positions s..e (cyclic) between j and j+1, forward or reversed, by reversals."""
    m = (e - s) % n + 1
    r1 = (j - e) % n
    r2 = n - m - r1
    if r1 <= r2:
        _reverse(seq, var, a, b, pos, nvar, s, j, n, rng_lohi)  # X R1 -> R1' X'
        if r1 > 0:
            _reverse(seq, var, a, b, pos, nvar, s, (s + r1 - 1) % n, n, rng_lohi)
        if forward:
            _reverse(seq, var, a, b, pos, nvar, (s + r1) % n, j, n, rng_lohi)
    else:
        j1 = (j + 1) % n
        _reverse(seq, var, a, b, pos, nvar, j1, e, n, rng_lohi)  # R2 X -> X' R2'
        if r2 > 0:
            _reverse(seq, var, a, b, pos, nvar, (j1 + m) % n, e, n, rng_lohi)
        if forward:
            _reverse(seq, var, a, b, pos, nvar, j1, (j1 + m - 1) % n, n, rng_lohi)


@njit(cache=True)
def _push(k, queue, inq, qstate, n):
    if not inq[k]:
        inq[k] = True
        queue[(qstate[0] + qstate[1]) % n] = k
        qstate[1] += 1


@njit(cache=True)
def _code(w, seg_of, pos, a, b):
    """Endpoint code 2 * position + role (0 entry, 1 exit) of vertex w; -1 if w is not an
    end of its segment as currently run (another corner of a patch raster)."""
    q = pos[seg_of[w]]
    if b[q] == w:
        return 2 * q + 1
    if a[q] == w:
        return 2 * q
    return -1


@njit(cache=True)
def _air(c, n):
    """Code of the other end of the air edge at endpoint c."""
    q = c >> 1
    return 2 * ((q + 1) % n) if c & 1 else 2 * ((q - 1) % n) + 1


@njit(cache=True)
def _vert(c, a, b):
    return b[c >> 1] if c & 1 else a[c >> 1]


@njit(cache=True)
def _reconnect(cuts, nc, E, seq, var, a, b, pos, nvar, n, rng_lohi, tmp, execute, sc):
    """Remove the air edges after positions ``cuts[:nc]`` (sorted), add the edges ``E``
    (pairs of endpoint codes).  True if that is one tour; with ``execute`` also apply it,
    rewriting every block but the longest (which stays in place)."""
    bs, be, bl = sc[8:11], sc[11:14], sc[14:17]
    for t in range(nc):
        prev = cuts[(t - 1) % nc]
        start = (prev + 1) % n
        bs[t], be[t] = 2 * start, 2 * cuts[t] + 1
        bl[t] = (cuts[t] - prev) % n
        if bl[t] == 0:
            bl[t] = n
    f = 0
    for t in range(nc):
        if bl[t] > bl[f]:
            f = t
    order, fwd, seen = sc[17:20], sc[20:23], sc[23:26]
    seen[0] = seen[1] = seen[2] = 0
    seen[f] = 1
    cur, cnt = be[f], 0
    while True:
        nxt = -1
        for e in range(nc):
            if E[2 * e] == cur:
                nxt = E[2 * e + 1]
            elif E[2 * e + 1] == cur:
                nxt = E[2 * e]
        if nxt < 0:
            return False
        t, st = -1, False
        for u in range(nc):
            if bs[u] == nxt:
                t, st = u, True
            elif be[u] == nxt:
                t, st = u, False
        if t < 0:
            return False
        if t == f:
            if not st or cnt != nc - 1:
                return False
            break
        if seen[t]:
            return False
        seen[t] = 1
        order[cnt], fwd[cnt] = t, 1 if st else 0
        cnt += 1
        cur = be[t] if st else bs[t]
    if not execute:
        return True
    m = 0
    for o in range(cnt):
        t = order[o]
        p0, ln = bs[t] >> 1, bl[t]
        for u in range(ln):
            q = (p0 + u) % n if fwd[o] else (p0 + ln - 1 - u) % n
            tmp[m, 0] = seq[q]
            if fwd[o]:
                tmp[m, 1], tmp[m, 2], tmp[m, 3] = var[q], a[q], b[q]
            else:
                tmp[m, 1], tmp[m, 2], tmp[m, 3] = (var[q] ^ 1) % nvar[seq[q]], b[q], a[q]
            m += 1
    w0 = (cuts[f] + 1) % n
    for u in range(m):
        q = (w0 + u) % n
        seq[q], var[q], a[q], b[q] = tmp[u, 0], tmp[u, 1], tmp[u, 2], tmp[u, 3]
        pos[seq[q]] = q
    w1 = (w0 + m - 1) % n
    if w0 <= w1:
        rng_lohi[0] = min(rng_lohi[0], w0)
        rng_lohi[1] = max(rng_lohi[1], w1)
    else:
        rng_lohi[0], rng_lohi[1] = 0, n - 1
    return True


@njit(cache=True)
def _try_3opt(p, C, seg_of, nb, seq, var, a, b, pos, nvar, n, eps, rng_lohi, tmp, touched):
    """Sequential 2-opt / 3-opt from the air edges at both ends of position p, candidates
    from the neighbour lists (gain criterion); applies the best and returns its change of
    length (0 if none), the segments next to the changed edges in ``touched``."""
    K = nb.shape[1]
    best = eps
    bcuts, cuts, E, bE = touched[26:29], touched[29:32], touched[32:38], touched[38:44]
    bnc = 0
    for r1 in range(2):
        c1 = 2 * p + r1
        t1 = _vert(c1, a, b)
        c2 = _air(c1, n)
        t2 = _vert(c2, a, b)
        g0 = C[t1, t2]
        tail1 = p if r1 == 1 else (p - 1) % n
        for i3 in range(K):
            w3 = nb[t2, i3]
            g1 = g0 - C[t2, w3]
            if g1 < -eps:
                continue
            c3 = _code(w3, seg_of, pos, a, b)
            if c3 < 0 or c3 == c1:
                continue
            tail2 = c3 >> 1 if c3 & 1 else ((c3 >> 1) - 1) % n
            if tail2 == tail1:
                continue
            c4 = _air(c3, n)
            t4 = _vert(c4, a, b)
            g = g1 + C[w3, t4] - C[t4, t1]
            if g > best:
                cuts[0], cuts[1] = min(tail1, tail2), max(tail1, tail2)
                E[2 * 0], E[2 * 0 + 1], E[2 * 1], E[2 * 1 + 1] = c2, c3, c4, c1
                if _reconnect(
                    cuts, 2, E, seq, var, a, b, pos, nvar, n, rng_lohi, tmp, False, touched
                ):
                    best, bnc = g, 2
                    for t in range(3):
                        bcuts[t] = cuts[t]
                    for t in range(6):
                        bE[t] = E[t]
            for i5 in range(K):
                w5 = nb[t4, i5]
                g2 = g1 + C[w3, t4] - C[t4, w5]
                if g2 < -eps:
                    continue
                c5 = _code(w5, seg_of, pos, a, b)
                if c5 < 0:
                    continue
                tail3 = c5 >> 1 if c5 & 1 else ((c5 >> 1) - 1) % n
                if tail3 == tail1 or tail3 == tail2:
                    continue
                c6 = _air(c5, n)
                t6 = _vert(c6, a, b)
                g = g2 + C[w5, t6] - C[t6, t1]
                if g > best:
                    x0, x1, x2 = tail1, tail2, tail3
                    if x0 > x1:
                        x0, x1 = x1, x0
                    if x1 > x2:
                        x1, x2 = x2, x1
                    if x0 > x1:
                        x0, x1 = x1, x0
                    cuts[0], cuts[1], cuts[2] = x0, x1, x2
                    E[2 * 0], E[2 * 0 + 1], E[2 * 1], E[2 * 1 + 1] = c2, c3, c4, c5
                    E[2 * 2], E[2 * 2 + 1] = c6, c1
                    if _reconnect(
                        cuts, 3, E, seq, var, a, b, pos, nvar, n, rng_lohi, tmp, False, touched
                    ):
                        best, bnc = g, 3
                        bcuts[:] = cuts
                        bE[:] = E
    if bnc == 0:
        return 0.0
    for e in range(bnc):
        touched[2 * e] = seq[bE[2 * e] >> 1]
        touched[2 * e + 1] = seq[bE[2 * e + 1] >> 1]
    _reconnect(bcuts, bnc, bE, seq, var, a, b, pos, nvar, n, rng_lohi, tmp, True, touched)
    return -best


@njit(cache=True)
def _vmap(x, vi, vj, m, step, n):
    """Map a position through the pending reversals vi/vj[:m] (step +1: real -> virtual,
    in order; -1: virtual -> real, backwards); returns (position, parity of flips).
    ``vj`` holds each reversal's span (last - first, cyclic)."""
    par = 0
    r = 0 if step > 0 else m - 1
    for _ in range(m):
        i = vi[r]
        span = vj[r]
        o = x - i
        if o < 0:
            o += n
        if o <= span:
            x = i + span - o
            if x >= n:
                x -= n
            par ^= 1
        r += step
    return x, par


@njit(cache=True)
def _va(x, a, b, vi, vj, m, n):
    """Entry vertex at virtual position x (the tour after the pending reversals)."""
    x0, par = _vmap(x, vi, vj, m, -1, n)
    return b[x0] if par else a[x0]


@njit(cache=True)
def _vb(x, a, b, vi, vj, m, n):
    """Exit vertex at virtual position x."""
    x0, par = _vmap(x, vi, vj, m, -1, n)
    return a[x0] if par else b[x0]


@njit(cache=True)
def _vpos(v, seg_of, pos, vi, vj, m, n):
    """Virtual position of vertex v's segment."""
    return _vmap(pos[seg_of[v]], vi, vj, m, 1, n)[0]


@njit(cache=True)
def _lk_options(
    t1, f, fwd, O, C, seg_of, nb, nbc, a, b, pos, n, eps, vi, vj, m, optv, opti, row, limit, kmax
):
    """The ``limit`` best next steps of a chain: candidates t3 of the free end f with the
    open path still shorter than the tour (gain criterion), sorted by the open-path length
    after the step (LK's look-ahead); returns how many."""
    cnt = 0
    sf = seg_of[f]
    for t in range(min(nb.shape[1], kmax)):
        g = O + nbc[f, t]
        if g >= eps:
            continue
        t3 = nb[f, t]
        if t3 == t1 or seg_of[t3] == sf:
            continue
        x0 = pos[seg_of[t3]]
        if a[x0] != t3 and b[x0] != t3:
            continue  # another corner of a patch raster: not on the tour
        q, par = _vmap(x0, vi, vj, m, 1, n)
        if fwd:
            aq = b[x0] if par else a[x0]
            bqm = _vb(q - 1 if q > 0 else n - 1, a, b, vi, vj, m, n)
            if aq == t3:
                on = g - C[bqm, t3]
            else:  # t3 exits q: flip q, then the 2-opt step (a sequential 3-opt)
                aqp = _va(q + 1 if q < n - 1 else 0, a, b, vi, vj, m, n)
                on = g + C[aq, aqp] - C[bqm, aq] - C[t3, aqp]
        else:
            bq = a[x0] if par else b[x0]
            aqp = _va(q + 1 if q < n - 1 else 0, a, b, vi, vj, m, n)
            if bq == t3:
                on = g - C[t3, aqp]
            else:
                bqm = _vb((q - 1) % n, a, b, vi, vj, m, n)
                on = g + C[bqm, bq] - C[bqm, t3] - C[bq, aqp]
        if cnt < limit:
            cnt += 1
            w = cnt - 1
        elif on < optv[row, limit - 1]:
            w = limit - 1
        else:
            continue
        while w > 0 and optv[row, w - 1] > on:
            optv[row, w] = optv[row, w - 1]
            opti[row, w] = opti[row, w - 1]
            w -= 1
        optv[row, w] = on
        opti[row, w] = t3
    return cnt


@njit(cache=True)
def _lk_step(p1, fwd, f, t3, seg_of, a, b, pos, n, vi, vj, m, log, d):
    """Step d of a chain, pending (not applied): add (f, t3), remove t3's air edge on the
    far side (flipping t3's segment first if needed) and close with (t4, t1) by one
    reversal; t1 is at position p1, f follows it if ``fwd``.  Returns (t4, the new free
    end; the number of pending reversals; t1's new position; the new orientation)."""
    q = _vpos(t3, seg_of, pos, vi, vj, m, n)
    log[d, 0] = 0
    if fwd:
        t4 = _vb(q - 1 if q > 0 else n - 1, a, b, vi, vj, m, n)
        flip = _va(q, a, b, vi, vj, m, n) != t3
        if flip:
            log[d, 6] = _va(q + 1 if q < n - 1 else 0, a, b, vi, vj, m, n)
        i, j = p1 + 1, q - 1
    else:
        t4 = _va(q + 1 if q < n - 1 else 0, a, b, vi, vj, m, n)
        flip = _vb(q, a, b, vi, vj, m, n) != t3
        if flip:
            log[d, 6] = _vb(q - 1 if q > 0 else n - 1, a, b, vi, vj, m, n)
        i, j = q + 1, p1 - 1
    if i >= n:
        i -= n
    if j < 0:
        j += n
    if flip:
        vi[m], vj[m] = q, 0
        m += 1
        log[d, 0] = 1
    span = j - i
    if span < 0:
        span += n
    if 2 * (span + 1) > n:  # reverse the complement, which holds t1: orientation turns
        i = j + 1 if j < n - 1 else 0
        span = n - span - 2
        o = p1 - i
        if o < 0:
            o += n
        p1 = i + span - o
        if p1 >= n:
            p1 -= n
        fwd = not fwd
    vi[m], vj[m] = i, span
    m += 1
    log[d, 3], log[d, 4], log[d, 5] = f, t3, t4
    return t4, m, p1, fwd


@njit(cache=True)
def _try_lk(
    t1,
    C,
    seg_of,
    nb,
    nbc,
    seq,
    var,
    a,
    b,
    pos,
    nvar,
    n,
    eps,
    rng_lohi,
    log,
    optv,
    opti,
    vi,
    vj,
    depth_max,
    breadth1,
    breadth2,
    kmax,
):
    """Lin-Kernighan chain from end vertex t1 on the 2n-vertex tour whose segment edges are
    never removed: remove t1's air edge, then repeatedly add an edge from the free end to a
    candidate and remove that vertex's air edge (a 2-opt step, or a 3-opt one that flips the
    candidate's segment first), as long as the open path stays shorter than the tour;
    ``breadth1`` / ``breadth2`` alternatives at the first two levels, then the best
    look-ahead only, up to ``depth_max`` steps.  The steps stay pending (positions mapped
    through the list of reversals) until a chain closes shorter: then its best closing is
    applied.  Returns (change of length, steps kept); (0, 0) and nothing changed if none."""
    p0 = pos[seg_of[t1]]
    fwd0 = b[p0] == t1
    f0 = a[p0 + 1 if p0 < n - 1 else 0] if fwd0 else b[p0 - 1 if p0 > 0 else n - 1]
    O0 = -C[t1, f0]
    best, bestd, bestm = -eps, 0, 0
    n0 = _lk_options(
        t1,
        f0,
        fwd0,
        O0,
        C,
        seg_of,
        nb,
        nbc,
        a,
        b,
        pos,
        n,
        eps,
        vi,
        vj,
        0,
        optv,
        opti,
        0,
        breadth1,
        kmax,
    )
    for i0 in range(n0):
        O1 = optv[0, i0]
        f1, m1, p11, fwd1 = _lk_step(
            p0, fwd0, f0, opti[0, i0], seg_of, a, b, pos, n, vi, vj, 0, log, 0
        )
        D = O1 + C[t1, f1]
        if D < best:
            best, bestd, bestm = D, 1, m1
        n1 = _lk_options(
            t1,
            f1,
            fwd1,
            O1,
            C,
            seg_of,
            nb,
            nbc,
            a,
            b,
            pos,
            n,
            eps,
            vi,
            vj,
            m1,
            optv,
            opti,
            1,
            breadth2,
            kmax,
        )
        for i1 in range(n1):
            O = optv[1, i1]
            f, m, p1, fwd = _lk_step(
                p11, fwd1, f1, opti[1, i1], seg_of, a, b, pos, n, vi, vj, m1, log, 1
            )
            depth = 2
            D = O + C[t1, f]
            if D < best:
                best, bestd, bestm = D, 2, m
            while depth < depth_max:
                if (
                    _lk_options(
                        t1,
                        f,
                        fwd,
                        O,
                        C,
                        seg_of,
                        nb,
                        nbc,
                        a,
                        b,
                        pos,
                        n,
                        eps,
                        vi,
                        vj,
                        m,
                        optv,
                        opti,
                        2,
                        1,
                        kmax,
                    )
                    == 0
                ):
                    break
                O = optv[2, 0]
                f, m, p1, fwd = _lk_step(
                    p1, fwd, f, opti[2, 0], seg_of, a, b, pos, n, vi, vj, m, log, depth
                )
                depth += 1
                D = O + C[t1, f]
                if D < best:
                    best, bestd, bestm = D, depth, m
            if bestd > 0:
                break
        if bestd > 0:
            for r in range(bestm):
                _reverse(seq, var, a, b, pos, nvar, vi[r], (vi[r] + vj[r]) % n, n, rng_lohi)
            return best, bestd
    return 0.0, 0


@njit(cache=True)
def _try_mirror(p, C, seq, var, a, b, nvar, n, eps, rng_lohi, max_run, touched):
    """Flip every segment of a run p..e (or s..p) in place, order kept: re-phases a
    boustrophedon raster (enter it at the other corner of the same side), a move whose
    every 2-/3-opt step on the way is uphill.  Applies the best run of at most ``max_run``
    segments; returns its change of length (0 if none)."""
    best, bs, be = -eps, -1, -1
    m_max = min(max_run, n - 1)
    pm = p - 1 if p > 0 else n - 1
    pp = p + 1 if p < n - 1 else 0
    # direction 0: runs p .. e; the edge into p stays, the edge out of e moves
    bsm = b[pm]
    head_in, head_out = C[bsm, b[p]], C[bsm, a[p]]
    D, e_, e1 = 0.0, p, pp
    for m in range(1, m_max + 1):
        if m > 1:
            k, e_ = e_, e1
            e1 = e1 + 1 if e1 < n - 1 else 0
            D += C[a[k], b[e_]] - C[b[k], a[e_]]
        d = head_in + C[a[e_], a[e1]] - head_out - C[b[e_], a[e1]] + D
        if d < best:
            best, bs, be = d, p, e_
    # direction 1: runs s .. p
    ae1 = a[pp]
    tail_in, tail_out = C[a[p], ae1], C[b[p], ae1]
    D, s_, sm = 0.0, p, pm
    for m in range(1, m_max + 1):
        if m > 1:
            k, s_ = s_, sm
            sm = sm - 1 if sm > 0 else n - 1
            D += C[a[s_], b[k]] - C[b[s_], a[k]]
        d = C[b[sm], b[s_]] + tail_in - C[b[sm], a[s_]] - tail_out + D
        if d < best:
            best, bs, be = d, s_, p
    if bs < 0:
        return 0.0
    m = be - bs + 1 if be >= bs else be - bs + 1 + n
    q = bs
    for _ in range(m):
        var[q] = _flip(var[q], nvar[seq[q]])
        a[q], b[q] = b[q], a[q]
        q = q + 1 if q < n - 1 else 0
    if bs <= be:
        rng_lohi[0] = min(rng_lohi[0], bs)
        rng_lohi[1] = max(rng_lohi[1], be)
    else:
        rng_lohi[0], rng_lohi[1] = 0, n - 1
    touched[0], touched[1] = seq[(bs - 1) % n], seq[bs]
    touched[2], touched[3] = seq[be], seq[(be + 1) % n]
    return best


@njit(cache=True)
def _local_search(
    C,
    ent,
    ext,
    L,
    nvar,
    seg_of,
    nb,
    nbc,
    seq,
    var,
    a,
    b,
    pos,
    queue,
    inq,
    qstate,
    rng_lohi,
    eps,
    tmp,
    touched,
    log,
    optv,
    opti,
    vi,
    vj,
    knobs,
):
    """Descend from the queued segments; returns the total change of tour length.
    ``knobs``: LK depth (0: sequential 3-opt instead), breadth at levels 1 and 2, LK
    candidates, longest run to re-phase."""
    n = seq.shape[0]
    K = nb.shape[1]
    lk_depth, breadth1, breadth2, lk_cand, max_run = (
        knobs[0],
        knobs[1],
        knobs[2],
        knobs[3],
        knobs[4],
    )  # noqa: E501
    total = 0.0
    if n < 3:
        return total
    while qstate[1] > 0:
        k = queue[qstate[0]]
        qstate[0] = (qstate[0] + 1) % n
        qstate[1] -= 1
        qstate[2] += 1
        inq[k] = False
        p = pos[k]
        pm = p - 1 if p > 0 else n - 1
        pp = p + 1 if p < n - 1 else 0
        # ---- in-place variant change
        if nvar[k] > 1:
            old = C[b[pm], a[p]] + C[b[p], a[pp]] + L[k, var[p]]
            bv, bd = -1, -eps
            for v in range(nvar[k]):
                d = C[b[pm], ent[k, v]] + C[ext[k, v], a[pp]] + L[k, v] - old
                if d < bd:
                    bd, bv = d, v
            if bv >= 0:
                var[p], a[p], b[p] = bv, ent[k, bv], ext[k, bv]
                rng_lohi[0] = min(rng_lohi[0], p)
                rng_lohi[1] = max(rng_lohi[1], p)
                total += bd
                _push(seq[pm], queue, inq, qstate, n)
                _push(seq[pp], queue, inq, qstate, n)
                _push(k, queue, inq, qstate, n)
                continue
        if lk_depth > 0:
            # ---- Lin-Kernighan chains from both ends of p (each removes its air edge)
            kept = 0
            for t1 in (a[p], b[p]):
                d, kept = _try_lk(
                    t1,
                    C,
                    seg_of,
                    nb,
                    nbc,
                    seq,
                    var,
                    a,
                    b,
                    pos,
                    nvar,
                    n,
                    eps,
                    rng_lohi,
                    log,
                    optv,
                    opti,
                    vi,
                    vj,
                    lk_depth,
                    breadth1,
                    breadth2,
                    lk_cand,
                )
                if kept > 0:
                    total += d
                    _push(seg_of[t1], queue, inq, qstate, n)
                    for dd in range(kept):
                        for c in range(3, 6):
                            _push(seg_of[log[dd, c]], queue, inq, qstate, n)
                        if log[dd, 0] > 0:
                            _push(seg_of[log[dd, 6]], queue, inq, qstate, n)
                    _push(k, queue, inq, qstate, n)
                    break
            if kept > 0:
                continue
            p = pos[k]
        else:
            # ---- sequential 2-opt / 3-opt from both ends of p
            d = _try_3opt(
                p, C, seg_of, nb, seq, var, a, b, pos, nvar, n, eps, rng_lohi, tmp, touched
            )
            if d < 0.0:
                total += d
                for t in range(6):
                    if touched[t] >= 0:
                        _push(touched[t], queue, inq, qstate, n)
                    touched[t] = -1
                _push(k, queue, inq, qstate, n)
                continue
        # ---- re-phase a run of segments (mirror it in place)
        d = _try_mirror(p, C, seq, var, a, b, nvar, n, eps, rng_lohi, max_run, touched)
        if d < 0.0:
            total += d
            for t in range(6):
                if touched[t] >= 0:
                    _push(touched[t], queue, inq, qstate, n)
                touched[t] = -1
            _push(k, queue, inq, qstate, n)
            continue
        # ---- Or-opt: blocks of 1-3 segments starting or ending at p
        moved = False
        for m in range(1, 4):
            if n - m < 2 or moved:
                break
            for side in range(2 if m > 1 else 1):
                s = p if side == 0 else p - m + 1
                if s < 0:
                    s += n
                e = s + m - 1
                if e >= n:
                    e -= n
                sm = s - 1 if s > 0 else n - 1
                e1 = e + 1 if e < n - 1 else 0
                gain = C[b[sm], a[s]] + C[b[e], a[e1]] - C[b[sm], a[e1]]
                if gain <= eps:
                    continue
                bd, bj, bfw, bvar = -eps, -1, True, -1
                single_var = m == 1 and nvar[seq[s]] > 2
                for end in range(2):
                    x = a[s] if end == 0 else b[e]
                    for t in range(K):
                        if nbc[x, t] > gain + eps:
                            continue
                        q = pos[seg_of[nb[x, t]]]
                        for jj in range(2):
                            j = q if jj == 0 else (q - 1 if q > 0 else n - 1)
                            off = j - sm
                            if off < 0:
                                off += n
                            if off <= m:  # j in s-1 .. e: not a move
                                continue
                            j1 = j + 1 if j < n - 1 else 0
                            base = C[b[j], a[j1]]
                            if single_var:
                                kk = seq[s]
                                for v in range(nvar[kk]):
                                    d = (
                                        C[b[j], ent[kk, v]]
                                        + C[ext[kk, v], a[j1]]
                                        + L[kk, v]
                                        - L[kk, var[s]]
                                        - base
                                        - gain
                                    )
                                    if d < bd:
                                        bd, bj, bfw, bvar = d, j, True, v
                            else:
                                d = C[b[j], a[s]] + C[b[e], a[j1]] - base - gain
                                if d < bd:
                                    bd, bj, bfw = d, j, True
                                d = C[b[j], b[e]] + C[a[s], a[j1]] - base - gain
                                if d < bd:
                                    bd, bj, bfw = d, j, False
                if bj >= 0:
                    bj1 = bj + 1 if bj < n - 1 else 0
                    tch = (seq[sm], seq[s], seq[e], seq[e1], seq[bj], seq[bj1])
                    if bvar >= 0:
                        kk = seq[s]
                        var[s], a[s], b[s] = bvar, ent[kk, bvar], ext[kk, bvar]
                    _move_block(seq, var, a, b, pos, nvar, s, e, bj, bfw, n, rng_lohi)
                    total += bd
                    for kk in tch:
                        _push(kk, queue, inq, qstate, n)
                    moved = True
                    break
    return total


@njit(cache=True)
def _tour_cost(C, L, seq, var, a, b):
    n = seq.shape[0]
    c = 0.0
    for p in range(n):
        c += L[seq[p], var[p]] + C[b[p], a[(p + 1) % n]]
    return c


@njit(cache=True)
def _long_edge(C, a, b, n, tournament):
    """Tail position of the longest of ``tournament`` random air edges: biased towards the
    jumps between patch rasters, which the neighbour lists rarely link."""
    best, bp = -1.0, 0
    for _ in range(tournament):
        p = np.random.randint(0, n)
        c = C[b[p], a[p + 1 if p < n - 1 else 0]]
        if c > best:
            best, bp = c, p
    return bp


@njit(cache=True)
def _longest_around(C, a, b, n, p, window):
    """Tail position of the longest air edge within ``window`` positions of p."""
    best, bp = -1.0, p
    q = (p - window) % n
    for _ in range(2 * window + 1):
        q1 = q + 1 if q < n - 1 else 0
        c = C[b[q], a[q1]]
        if c > best:
            best, bp = c, q
        q = q1
    return bp


@njit(cache=True)
def _ils(
    C,
    ent,
    ext,
    L,
    nvar,
    seg_of,
    nb,
    seq,
    var,
    kicks,
    seed,
    eps,
    long_share,
    tournament,
    slack,
    near_share,
    window,
    knobs,
    dirty,
):
    np.random.seed(seed)
    n = seq.shape[0]
    K = nb.shape[1]
    a = np.empty(n, np.int64)
    b = np.empty(n, np.int64)
    pos = np.empty(n, np.int64)
    for p in range(n):
        a[p], b[p] = ent[seq[p], var[p]], ext[seq[p], var[p]]
        pos[seq[p]] = p
    queue = np.empty(n, np.int64)
    inq = np.zeros(n, np.bool_)
    qstate = np.zeros(3, np.int64)  # head, length, segments popped so far
    rng_lohi = np.array([n, -1], np.int64)
    if dirty.shape[0] == 0:
        for p in range(n):
            _push(seq[p], queue, inq, qstate, n)
    for k in dirty:
        _push(k, queue, inq, qstate, n)
    tmp = np.empty((n, 4), np.int64)
    touched = np.full(48, -1, np.int64)  # [0:6] touched segments, then scratch
    log = np.zeros((max(knobs[0], 2), 8), np.int64)
    optv = np.zeros((3, max(K, 1)))
    opti = np.zeros((3, max(K, 1)), np.int64)
    vi = np.zeros(2 * max(knobs[0], 2), np.int64)
    vj = np.zeros(2 * max(knobs[0], 2), np.int64)
    nbc = np.empty(nb.shape)
    for i in range(nb.shape[0]):
        for t in range(nb.shape[1]):
            nbc[i, t] = C[i, nb[i, t]]
    _local_search(
        C,
        ent,
        ext,
        L,
        nvar,
        seg_of,
        nb,
        nbc,
        seq,
        var,
        a,
        b,
        pos,
        queue,
        inq,
        qstate,
        rng_lohi,
        eps,
        tmp,
        touched,
        log,
        optv,
        opti,
        vi,
        vj,
        knobs,
    )
    cur = _tour_cost(C, L, seq, var, a, b)
    history = np.empty(kicks + 1)
    history[0] = cur
    if n < 8:
        return seq, var, history[:1], qstate[2]
    s0, v0, a0, b0 = seq.copy(), var.copy(), a.copy(), b.copy()
    sb, vb, best = seq.copy(), var.copy(), cur
    cuts = np.empty(3, np.int64)
    for it in range(kicks):
        rng_lohi[0], rng_lohi[1] = n, -1
        # three cut positions: a random segment and spatial neighbours of it
        r = np.random.random()
        if r < long_share:
            c1 = _long_edge(C, a, b, n, tournament)
            c2 = _long_edge(C, a, b, n, tournament)
            c3 = _long_edge(C, a, b, n, tournament)
        elif r < long_share + near_share:
            # a long edge, and the longest edges near two of its spatial neighbours
            c1 = _long_edge(C, a, b, n, tournament)
            u = a[(c1 + 1) % n] if np.random.random() < 0.5 else b[c1]
            c2 = _longest_around(C, a, b, n, pos[seg_of[nb[u, np.random.randint(0, K)]]], window)
            u = a[(c2 + 1) % n] if np.random.random() < 0.5 else b[c2]
            c3 = _longest_around(C, a, b, n, pos[seg_of[nb[u, np.random.randint(0, K)]]], window)
        else:
            c1 = np.random.randint(0, n)
            u = a[c1] if np.random.random() < 0.5 else b[c1]
            c2 = pos[seg_of[nb[u, np.random.randint(0, K)]]]
            u = a[c2] if np.random.random() < 0.5 else b[c2]
            c3 = pos[seg_of[nb[u, np.random.randint(0, K)]]]
        if c1 == c2:
            c2 = (c1 + 1 + np.random.randint(0, 50)) % n
        if c3 == c1 or c3 == c2:
            c3 = (max(c1, c2) + 1 + np.random.randint(0, 50)) % n
        if c1 == c2 or c2 == c3 or c1 == c3:
            history[it + 1] = best
            continue
        cuts[0], cuts[1], cuts[2] = c1, c2, c3
        cuts.sort()
        x, y, z = cuts[0], cuts[1], cuts[2]
        # blocks (x, y], (y, z], (z, x] - swap the two adjacent ones with the least work
        lb, lc, la = y - x, z - y, n - (z - x)
        d = (
            C[b[x], a[(y + 1) % n]]
            + C[b[z], a[(x + 1) % n]]
            + C[b[y], a[(z + 1) % n]]
            - C[b[x], a[(x + 1) % n]]
            - C[b[y], a[(y + 1) % n]]
            - C[b[z], a[(z + 1) % n]]
        )
        kt = (seq[x], seq[(x + 1) % n], seq[y], seq[(y + 1) % n], seq[z], seq[(z + 1) % n])
        if la >= lb and la >= lc:  # swap B and C
            s, e, j = (x + 1) % n, y, z
        elif lb >= lc:  # B is the longest: move C after A
            s, e, j = (y + 1) % n, z, x
        else:  # C is the longest: move A after B
            s, e, j = (z + 1) % n, x, y
        _move_block(seq, var, a, b, pos, nvar, s, e, j, True, n, rng_lohi)
        for kk in kt:
            _push(kk, queue, inq, qstate, n)
        d += _local_search(
            C,
            ent,
            ext,
            L,
            nvar,
            seg_of,
            nb,
            nbc,
            seq,
            var,
            a,
            b,
            pos,
            queue,
            inq,
            qstate,
            rng_lohi,
            eps,
            tmp,
            touched,
            log,
            optv,
            opti,
            vi,
            vj,
            knobs,
        )
        lo, hi = rng_lohi[0], rng_lohi[1]
        if d <= eps or cur + d <= best + slack:
            cur += d
            for p in range(lo, hi + 1):
                s0[p], v0[p], a0[p], b0[p] = seq[p], var[p], a[p], b[p]
            if cur < best - eps:
                best = cur
                sb[:], vb[:] = seq, var
        else:
            for p in range(lo, hi + 1):
                seq[p], var[p], a[p], b[p] = s0[p], v0[p], a0[p], b0[p]
                pos[seq[p]] = p
        history[it + 1] = best
    return sb, vb, history, qstate[2]


def _prepare(C, seg_of, neighbours: int, alpha: bool, pi, accept: float):
    """Candidate lists, the tie tolerance and the acceptance slack of one problem."""
    k = int(max(1, min(neighbours, int((seg_of >= 0).sum()) - 2)))
    pi = np.zeros(len(C)) if pi is None else np.ascontiguousarray(pi, np.float64)
    nb = _alpha_neighbours(C, seg_of, k, pi) if alpha else _neighbours(C, seg_of, k)
    eps = 1e-10 * max(float(C.max()), 1.0)
    slack = float(accept) * float(np.median(C[nb[:, 0], np.arange(len(C))]))
    return nb, eps, slack


def _arrays(P: Problem):
    return (
        np.ascontiguousarray(P.C, dtype=np.float64),
        np.ascontiguousarray(P.ent, dtype=np.int64),
        np.ascontiguousarray(P.ext, dtype=np.int64),
        np.ascontiguousarray(P.L, dtype=np.float64),
        np.ascontiguousarray(P.nvar, dtype=np.int64),
        np.ascontiguousarray(P.seg_of, dtype=np.int64),
    )


def block_problem(P: Problem, seq: np.ndarray, var: np.ndarray, cuts: np.ndarray):
    """The tour cut at the air edges after positions ``cuts`` into blocks, as a problem of
    its own: each block a segment with the four variants of a patch raster (run as is,
    backwards, every segment flipped in place, both), priced by ``P.C``.  Every tour of it
    expands (:func:`expand_blocks`) to a tour of ``P`` of exactly its length.  Returns the
    block problem and each block's (first position, last position) in ``seq``."""
    n = len(seq)
    cuts = np.unique(np.asarray(cuts, np.int64) % n)
    a, b = P.ent[seq, var], P.ext[seq, var]
    first = np.roll(cuts, 1) + 1
    first[0] = cuts[-1] + 1 - n  # the block across the end of the array
    last = cuts
    pos = np.arange(-n, n)
    lin = lambda x: x % n  # noqa: E731
    p = lin(pos)
    run = P.L[seq, var][p]
    link = P.C[b[p], a[lin(pos + 1)]]
    mlink = P.C[a[p], b[lin(pos + 1)]]
    cs = np.concatenate([[0.0], np.cumsum(run)])
    cl = np.concatenate([[0.0], np.cumsum(link)])
    cm = np.concatenate([[0.0], np.cumsum(mlink)])
    f0, l0 = first + n, last + n  # indices into the doubled range
    inner = cs[l0 + 1] - cs[f0]
    len0 = inner + cl[l0] - cl[f0]
    len2 = inner + cm[l0] - cm[f0]
    fa, fb, la, lb = a[lin(first)], b[lin(first)], a[last], b[last]
    corners = np.stack([fa, lb, fb, la], axis=1)  # entries of variants 0-3
    exits = np.stack([lb, fa, la, fb], axis=1)
    single = first == last
    nvar = np.where(single, np.minimum(2, P.nvar[seq[last]]), 4)
    ids, inv = np.unique(np.concatenate([corners.ravel(), exits.ravel()]), return_inverse=True)
    m = len(cuts)
    ent = inv[: 4 * m].reshape(m, 4)
    ext = inv[4 * m :].reshape(m, 4)
    L = np.stack([len0, len0, len2, len2], axis=1)
    for v in range(4):  # columns beyond nvar repeat the valid ones
        col = v % nvar
        ent[:, v] = ent[np.arange(m), col]
        ext[:, v] = ext[np.arange(m), col]
        L[:, v] = L[np.arange(m), col]
    seg_of = np.full(len(ids), -1, np.int64)
    seg_of[ent.ravel()] = np.repeat(np.arange(m), 4)
    Q = Problem(P.C[np.ix_(ids, ids)], ent, ext, L, nvar.astype(np.int64), seg_of, 0, m)
    return Q, np.stack([first, last], axis=1)


def expand_blocks(P: Problem, seq, var, blocks, bseq, bvar):
    """The tour of ``P`` that runs the blocks in order ``bseq``, variants ``bvar``."""
    n = len(seq)
    out_s, out_v = [], []
    for k, v in zip(bseq, bvar, strict=True):
        f, l_ = blocks[k]
        idx = np.arange(f, l_ + 1) % n
        if v & 1:
            idx = idx[::-1]
        s, vv = seq[idx], var[idx]
        if (v & 1) ^ ((v >> 1) & 1):
            vv = (vv ^ 1) % P.nvar[s]
        out_s.append(s)
        out_v.append(vv)
    return np.concatenate(out_s), np.concatenate(out_v)


def _run(arrays, nb, eps, slack, seq, var, kicks, seed, o, dirty=None):
    """One call of the compiled search: local search (from the ``dirty`` segments, default
    all), then ``kicks`` kicks.  Returns (seq, var, best length after each kick, segments
    searched from)."""
    C, ent, ext, L, nvar, seg_of = arrays
    return _ils(
        C,
        ent,
        ext,
        L,
        nvar,
        seg_of,
        nb,
        np.array(seq, np.int64),
        np.array(var, np.int64),
        int(kicks),
        int(seed),
        eps,
        float(o["long_share"]),
        int(o["tournament"]),
        slack,
        float(o["near_share"]),
        int(o["window"]),
        np.array([o[k] for k in ("lk_depth", "breadth1", "breadth2", "lk_cand", "max_run")]),
        np.zeros(0, np.int64) if dirty is None else np.asarray(dirty, np.int64),
    )


def _relink(P: Problem, arrays, ctx, seq, var, cuts, kicks_per_block, seed, o, block_o=None):
    """The tour cut at the air edges after positions ``cuts``, the order and variants of the
    blocks searched as a problem of their own (:func:`block_problem`, the search
    ``block_o`` there, default ``o``, ``kicks_per_block`` kicks per block), expanded and
    polished from the block ends (the search ``o``).  Returns the result if it is shorter,
    else the tour as it was, and the number of blocks."""
    nb, eps, slack = ctx
    Q, blocks = block_problem(P, seq, var, cuts)
    qa = _arrays(Q)
    qnb, qeps, qslack = _prepare(qa[0], qa[5], o["neighbours"], o["alpha"], None, o["accept"])
    ident = (np.arange(Q.n), np.zeros(Q.n, np.int64))
    bo = o if block_o is None else block_o
    bs, bv, _, _ = _run(qa, qnb, qeps, qslack, *ident, kicks_per_block * Q.n, seed, bo)
    ns, nv = expand_blocks(P, seq, var, blocks, bs, bv)
    ends = np.unique(seq[blocks % len(seq)])  # the segments next to a changed air edge
    ns, nv, _, _ = _run(arrays, nb, eps, slack, ns, nv, 0, seed, o, ends)  # no kicks: no randomness
    if P.cost(ns, nv) < P.cost(seq, var) - eps:
        return (ns, nv), Q.n
    return (seq, var), Q.n


def _block_round(P: Problem, arrays, ctx, seq, var, m: int, seed: int, o: dict, block_kicks: int):
    """A block step: the tour cut at its ``m`` longest air edges, re-linked
    (:func:`_relink`; plain 3-opt local search on the blocks, it is small); the result if
    it is shorter, else the tour as it was."""
    if m < 4 or P.n < 8:
        return seq, var
    C = arrays[0]
    a, b = P.ent[seq, var], P.ext[seq, var]
    cuts = np.argsort(-C[b, np.roll(a, -1)], kind="stable")[:m]
    three_opt = dict(o, lk_depth=0)
    return _relink(P, arrays, ctx, seq, var, cuts, block_kicks, seed, o, three_opt)[0]


#: what one kick of a merge's block problem is charged, in kicks of the budget: chosen so
#: that a CPU target is used up (with 1.5 the runs at 2000 strokes ended at 3.35 s of 4.3 s
#: on average, with 0.7 at 3.7 s; later rounds' kicks are cheaper than the first two's)
MERGE_KICK_COST = 0.7

#: instances from this many segments on are searched by two merged searches (at 500 strokes
#: two were no better than one: issue 22, docs/ttoi.md)
TWO_SEARCHES_FROM = 1000

#: below :data:`TWO_SEARCHES_FROM` segments: short searches from this many starts (nearest
#: neighbour from the fixed segment and from random ones), merged into the tour the one
#: search goes on from - the start decides the basin a search ends in (clustered_500_s2:
#: +0.23 ... +1.76 % over six starts at the same CPU), and merging local optima from
#: different basins keeps what each got right
STARTS = 4

#: the share of :func:`default_kicks` the short searches get, all together
START_SHARE = 0.45


def differing_edges(P: Problem, tour_a, tour_b) -> np.ndarray:
    """Positions p of ``tour_a`` whose air edge (after p) is not an air edge of ``tour_b``."""
    (sa, va), (sb, vb) = tour_a, tour_b
    a, b = P.ent[sa, va], P.ext[sa, va]
    a2, b2 = P.ent[sb, vb], P.ext[sb, vb]
    M = np.int64(P.C.shape[0])
    na, nb_ = np.roll(a, -1), np.roll(a2, -1)
    key_a = np.minimum(b, na) * M + np.maximum(b, na)
    key_b = np.minimum(b2, nb_) * M + np.maximum(b2, nb_)
    return np.flatnonzero(~np.isin(key_a, key_b))


def _merge_step(P: Problem, arrays, ctx, tour_a, tour_b, seed: int, o: dict, merge_kicks: int):
    """Tour merging: the better tour cut at every air edge the other does not have, the
    blocks (runs both tours share) re-linked (:func:`_relink`, the full local search there,
    ``merge_kicks`` kicks per block).  Returns the shorter of that and the better
    parent, and the number of blocks (0: no merge, the tours were nearly the same)."""
    if P.cost(*tour_b) < P.cost(*tour_a):
        tour_a, tour_b = tour_b, tour_a
    cuts = differing_edges(P, tour_a, tour_b)
    if len(cuts) < 4:
        return tour_a, 0
    return _relink(P, arrays, ctx, *tour_a, cuts, merge_kicks, seed, o)


def _short_searches(
    P, arrays, ctx, start_tour, n_starts, kicks, seed, o, block_kicks, max_blocks, merge_kicks
):
    """``n_starts`` short searches, merged: the first from ``start_tour`` (already a local
    optimum), the others from nearest-neighbour tours that begin at random segments;
    each runs ``kicks`` kicks in two parts, a block step (n/8, then n/4 blocks) after each;
    then the best is merged with each of the others in turn, best first
    (:func:`_merge_step`).  Returns the merged tour, the best length after each kick (the
    merges' kicks charged as in the rounds, :data:`MERGE_KICK_COST`), and the CPU seconds
    the kicks and the block steps took."""
    nb, eps, slack = ctx
    C = arrays[0]
    rng = np.random.default_rng(seed)
    others = [int(k) for k in rng.permutation(P.n) if k != P.fixed][: n_starts - 1]
    runs = []
    history = [P.cost(*start_tour)]
    t_kicks = t_blocks = 0.0
    for i in range(n_starts):
        sd = seed + 15485863 * (i + 1)
        s, v = start_tour if i == 0 else _greedy(C, *arrays[1:5], others[i - 1])
        dirty = s[:1] if i == 0 else None  # a greedy tour: a full descent first
        for j, k in enumerate(even_split(kicks, 2)):
            c0 = time.process_time()
            s, v, h, _ = _run(arrays, nb, eps, slack, s, v, k, sd + 7919 * j, o, dirty)
            history.extend(h[1:].tolist())
            c1 = time.process_time()
            m = min(int((0.125, 0.25)[j] * P.n), max_blocks)
            s, v = _block_round(P, arrays, ctx, s, v, m, sd + j, o, block_kicks)
            t_kicks, t_blocks = t_kicks + c1 - c0, t_blocks + time.process_time() - c1
            history[-1] = min(history[-1], P.cost(s, v))
            dirty = s[:1]
        runs.append((s, v))
    runs.sort(key=lambda t: P.cost(*t))
    tour = runs[0]
    for i, other in enumerate(runs[1:]):
        tour, q = _merge_step(P, arrays, ctx, tour, other, seed + i, o, merge_kicks)
        history.extend([P.cost(*tour)] * int(MERGE_KICK_COST * q * merge_kicks))
    return tour[0], tour[1], history, t_kicks, t_blocks


def ils(
    P: Problem,
    *,
    seed: int = 0,
    kicks: int | None = None,
    neighbours: int = 8,
    alpha: bool = True,
    long_share: float = 0.1,
    near_share: float = 0.7,
    window: int = 12,
    tournament: int = 16,
    accept: float = 0.3,
    jitter: float = 0.0,
    start: tuple[np.ndarray, np.ndarray] | None = None,
    pi: np.ndarray | None = None,
    return_info: bool = False,
    lk_depth: int = 6,
    breadth: tuple[int, int] = (3, 1),
    lk_candidates: int = 5,
    max_run: int = 48,
    rounds: int = 12,
    block_shares: tuple[float, ...] = (0.125, 0.25, 0.0625),
    block_kicks: int = 4,
    max_blocks: int = 256,
    trajectories: int | None = None,
    merge_every: int = 2,
    merge_kicks: int = 3,
    time_limit: float | None = None,
    cpu_target: float | bool | None = None,
    starts: int | None = None,
    start_share: float = START_SHARE,
):
    """Returns the best (seq, var) and the tour length after each kick.

    ``kicks`` (default :func:`default_kicks`) is the deterministic budget, spent in
    ``rounds`` parts (:func:`round_shares`: rounds 0 and 1 get ``default_kicks / rounds``
    each, the others share the rest) with a block step between them (``block_shares`` of the
    segments cut, cycling; ``block_kicks`` kicks per block); ``start`` an optional
    initial (seq, var) instead of the nearest-neighbour tour.  ``lk_depth`` 0 uses the
    sequential 3-opt of issue 15 instead of Lin-Kernighan chains.

    ``trajectories`` 2 (default from :data:`TWO_SEARCHES_FROM` segments on, else 1: a
    single search, the tours of before): two searches from the same first descent, each
    round's kicks split between them (each with its own random numbers and block steps);
    after every ``merge_every`` rounds and before the last round the two best tours are
    merged (:func:`_merge_step`: the air edges both have are kept, the rest searched as a
    block problem with ``merge_kicks`` kicks per block, charged to the budget of the
    rounds after it) and both go on from the merged tour; the last round is one search.

    ``starts`` (default :data:`STARTS` with one search, else 1): that many short searches
    first (``start_share`` of :func:`default_kicks` together, whatever the budget), from
    the start tour and from nearest-neighbour tours beginning at random segments, merged
    into the tour the rounds go on from (:func:`_short_searches`); their kicks and the
    merges' are part of the count.  A count smaller than they need runs one search.

    ``cpu_target`` (seconds of process CPU for the whole call; ``True``:
    :func:`default_cpu_target`), used when ``kicks`` is None: rounds 0 and 1 run their
    default shares, then the kick count is set from what their kicks and block steps
    cost on this instance and this machine (dense instances get fewer kicks, cheap ones
    more; at most 4 x the default; the merges' kicks are part of the count); with short
    searches from several starts, from what their kicks and block steps cost instead.  Not
    reproducible across machines or loads, but the count chosen (``info["iterations"]``,
    ``stopped_by == "cpu_target"``) replays the same tour as ``kicks``.
    """
    o = _search_options(
        long_share=long_share,
        near_share=near_share,
        window=window,
        tournament=tournament,
        lk_depth=lk_depth,
        breadth=breadth,
        lk_candidates=lk_candidates,
        max_run=max_run,
        neighbours=neighbours,
        alpha=alpha,
        accept=accept,
    )
    c_start = time.process_time()
    first = -(-default_kicks(P.n) // max(1, int(rounds)))
    if cpu_target is True:
        cpu_target = default_cpu_target(P.n)
    adaptive = kicks is None and cpu_target not in (None, False)
    if adaptive and not (np.isfinite(cpu_target) and cpu_target > 0):
        raise ConfigError(f"ils cpu_target must be > 0 s, got {cpu_target}")
    if trajectories is None:
        trajectories = 2 if P.n >= TWO_SEARCHES_FROM else 1
    if int(trajectories) not in (1, 2):
        raise ConfigError(f"ils trajectories must be 1 or 2, got {trajectories}")
    budget = default_kicks(P.n) if kicks is None else int(kicks)
    arrays = _arrays(P)
    C = arrays[0]
    if jitter > 0:
        u = np.random.default_rng(12345).random(C.shape)
        arrays = (C * (1.0 + jitter * (u + u.T)), *arrays[1:])
        C = arrays[0]
    nb, eps, slack = _prepare(C, arrays[5], neighbours, alpha, pi, accept)
    if start is None:
        seq, var = _greedy(C, *arrays[1:5], int(P.fixed))
    else:
        seq, var = (np.array(x, np.int64) for x in start)
    rounds = max(1, int(rounds))
    history = []
    stopped = "iterations" if P.n >= 8 else "complete"
    deadline = None
    rate = None
    if P.n >= 8:  # the descent from the start alone, so that the kicks can be timed
        seq, var, h, _ = _run(arrays, nb, eps, slack, seq, var, 0, seed, o)
    n_traj = int(trajectories) if P.n >= 8 else 1
    if starts is None:
        starts = STARTS if n_traj == 1 else 1
    if int(starts) < 1 or (int(starts) > 1 and n_traj > 1):
        raise ConfigError(f"ils starts must be >= 1, and 1 with two searches, got {starts}")
    if not 0.0 < start_share < 1.0:
        raise ConfigError(f"ils start_share must be between 0 and 1, got {start_share}")
    per_start = int(start_share * default_kicks(P.n)) // int(starts)
    used = 0  # kicks spent before the rounds: the short searches and their merges
    if int(starts) > 1 and P.n >= 8 and budget >= int(starts) * per_start:
        seq, var, h, t_start_kicks, t_start_blocks = _short_searches(
            P, arrays, (nb, eps, slack), (seq, var), int(starts), per_start, seed, o,
            block_kicks, max_blocks, merge_kicks,
        )  # fmt: skip
        history, used = h, len(h) - 1
        if adaptive:  # the kick count from what the short searches' kicks cost
            per_kick = max(t_start_kicks, 1e-9) / (int(starts) * per_start)
            left = float(cpu_target) - (time.process_time() - c_start)
            left -= (rounds - 1) * t_start_blocks / (2 * int(starts))
            budget = used + min(max(0, int(left / per_kick)), 4 * default_kicks(P.n) - used)
            rate, stopped, adaptive = 1.0 / per_kick, "cpu_target", False
    shares = round_shares(budget - used, rounds, first, 2)
    merge_every = max(1, int(merge_every))
    # merges after every merge_every rounds and before the last round (run by one search)
    merges = [r for r in range(rounds - 1) if (r + 1) % merge_every == 0 or r == rounds - 2]
    merges = merges if n_traj > 1 else []
    tours = [(seq, var)] + [(seq.copy(), var.copy()) for _ in range(n_traj - 1)]
    t_kicks = t_blocks = 0.0
    measured = 2  # rounds timed before an adaptive budget is fixed
    for r in range(rounds):
        if deadline is not None and deadline.over():
            stopped = "time_limit"
            break
        dirty = None if P.n < 8 or r > 0 else seq[:1]  # round 0: already a local optimum
        c0 = time.process_time()
        parts = even_split(shares[r], n_traj)
        for w in range(n_traj):
            s, v = tours[w]
            s, v, h, _ = _run(
                arrays, nb, eps, slack, s, v, parts[w], seed + 7919 * r + 104729 * w, o, dirty
            )
            tours[w] = (s, v)
            history.extend((h[1:] if history else h).tolist())
        c1 = time.process_time()
        t_kicks += c1 - c0
        if r == 0 and time_limit is not None:
            deadline = Deadline(time_limit)
        m = int(block_shares[r % len(block_shares)] * P.n) if block_shares else 0
        m = min(m, max_blocks)
        for w in range(n_traj):
            if r < rounds - 1:
                sd = seed + r + 104729 * w
                ctx = (nb, eps, slack)
                tours[w] = _block_round(P, arrays, ctx, *tours[w], m, sd, o, block_kicks)
                history[-1] = min(history[-1], P.cost(*tours[w]))
        t_blocks += time.process_time() - c1
        if adaptive and r == measured - 1 and r < rounds - 1 and P.n >= 8:
            done = sum(shares[:measured])
            per_kick = max(t_kicks, 1e-9) / max(done, 1)
            blocks_left = rounds - 1 - measured
            left = float(cpu_target) - (time.process_time() - c_start)
            left -= blocks_left * t_blocks / measured
            budget = done + max(0, int(left / per_kick))
            budget = min(budget, 4 * default_kicks(P.n) - used)
            shares = round_shares(budget, rounds, first, measured)
            rate = 1.0 / per_kick
            stopped = "cpu_target"
        if r in merges:
            t, q = _merge_step(
                P, arrays, (nb, eps, slack), tours[0], tours[1], seed + r, o, merge_kicks
            )
            # the merge's kicks come out of the rounds after it, so that the count still
            # sets the CPU time
            rest = sum(shares[r + 1 :])
            spent = min(rest, int(MERGE_KICK_COST * q * merge_kicks))
            left, k = rest - spent, rounds - 1 - r
            shares[r + 1 :] = even_split(left, k)
            history.extend([min(history[-1], P.cost(*t))] * spent)
            tours = [t] if r == merges[-1] else [t, (t[0].copy(), t[1].copy())]
            n_traj = len(tours)
        seq, var = min(tours, key=lambda t: P.cost(*t))
    history = np.minimum.accumulate(np.array(history))
    seq, var = P.canonical(seq, var)
    info = {"iterations": len(history) - 1, "stopped_by": stopped}
    if rate is not None:
        info["kicks_per_cpu_second"] = rate
    return (seq, var, history, info) if return_info else (seq, var, history)


def _search_options(**kw) -> dict:
    """The compiled search's settings from :func:`ils`' keyword arguments (its defaults
    for those not given)."""
    kw = {**ils.__kwdefaults__, **kw}
    return {
        **{k: kw[k] for k in ("long_share", "near_share", "window", "tournament")},
        **{k: kw[k] for k in ("neighbours", "alpha", "accept")},
        "lk_depth": int(kw["lk_depth"]),
        "breadth1": int(kw["breadth"][0]),
        "breadth2": int(kw["breadth"][1]),
        "lk_cand": int(kw["lk_candidates"]),
        "max_run": int(kw["max_run"]),
    }


class Descent:
    """ils' compiled local search alone, no kicks (variant change, Lin-Kernighan chains,
    re-phasing, Or-opt from a queue of dirty segments): the repair step of a solver that
    builds tours itself, as the ant colony's ants do. Candidate lists are built once."""

    def __init__(self, P: Problem, **options):
        self.P, self.arrays = P, _arrays(P)
        self.o = _search_options(**options)
        o = self.o
        self.nb, self.eps, self.slack = _prepare(
            self.arrays[0], self.arrays[5], o["neighbours"], o["alpha"], None, o["accept"]
        )

    def __call__(self, seq, var, dirty=None) -> tuple[np.ndarray, np.ndarray, float]:
        """The local optimum reached from (seq, var), searched from the segments in
        ``dirty`` (default all), canonical, and its length."""
        args = (self.arrays, self.nb, self.eps, self.slack, seq, var, 0, 0, self.o, dirty)
        s, v, _, _ = _run(*args)
        s, v = self.P.canonical(s, v)
        return s, v, self.P.cost(s, v)
