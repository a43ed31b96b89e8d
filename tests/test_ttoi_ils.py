"""The default solver (ils), the Held-Karp bound, the multi-patch generator, the LKH transform."""

from __future__ import annotations

import sys
import types

import numpy as np
import pytest
from ttoi_helpers import brute_force, patch_grid, random_problem

from stack.errors import ConfigError
from stack.ttoi import AirMoveCost, EuclideanCost, cost_matrix, endpoint_instance, patch_instance
from stack.ttoi.bound import held_karp_bound
from stack.ttoi.instances import instance_json, multipatch, patch_sizes
from stack.ttoi.solvers import Problem, solve_problem
from stack.ttoi.solvers.common import check_solution
from stack.ttoi.solvers.exact import solve_exact
from stack.ttoi.solvers.ils import ils


def multipatch_problem(n: int, seed: int = 3) -> Problem:
    mp = multipatch(n, seed=seed)
    inst = endpoint_instance(mp.starts, mp.ends)
    return Problem.build(inst, cost_matrix(EuclideanCost(), inst.points))


def test_generator_is_seeded_and_makes_patches_of_5_to_40():
    a, b = multipatch(300, seed=5), multipatch(300, seed=5)
    assert np.array_equal(a.starts, b.starts) and np.array_equal(a.ends, b.ends)
    assert not np.array_equal(a.starts, multipatch(300, seed=6).starts)
    sizes = np.bincount(a.patch)
    assert a.n == 300 and sizes.sum() == 300 and sizes.min() >= 5 and sizes.max() <= 40
    for n in (5, 7, 44, 45, 81, 2000):
        s = patch_sizes(n, np.random.default_rng(n))
        assert sum(s) == n and min(s) >= 5 and max(s) <= 40, (n, s)
    js = instance_json(a)
    assert js["units"] == "mm" and len(js["segments"]) == 300


def test_same_seed_same_tour():
    P = multipatch_problem(150)
    t1 = solve_problem(P, "ils", seed=4, iterations=3000)
    t2 = solve_problem(P, "ils", seed=4, iterations=3000)
    assert t1.visits == t2.visits and t1.total_length == t2.total_length
    assert t1.stopped_by == "iterations" and t1.iterations == 3000
    # a longer budget never ends worse (the best so far is monotone)
    assert np.all(np.diff(t1.history) <= 1e-9)


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("home", [False, True])
def test_ils_finds_the_optimum_of_small_instances(seed, home):
    """ils itself (not its exact fallback) against the DP on 10 segments."""
    P = random_problem(10, seed, home)
    seq, var, history = ils(P, seed=seed, kicks=3000)
    check_solution(P, seq, var)
    assert P.cost(seq, var) == pytest.approx(history[-1], rel=1e-9)
    assert P.cost(seq, var) == pytest.approx(solve_exact(P)[2], rel=1e-9)


def test_ils_gap_on_a_generated_multipatch_instance_is_zero():
    """Three small patches (13 strokes): brute force is out of reach, the DP is exact."""
    mp = multipatch(13, seed=2)
    inst = endpoint_instance(mp.starts, mp.ends)
    P = Problem.build(inst, cost_matrix(EuclideanCost(), inst.points))
    seq, var, _ = ils(P, seed=0, kicks=5000)
    assert P.cost(seq, var) == pytest.approx(solve_exact(P)[2], rel=1e-9)


def test_ils_handles_patch_corners():
    rasters = patch_grid(4, seed=3)
    cost = AirMoveCost(retract=0.05)
    inst, _ = patch_instance(rasters, cost)
    P = Problem.build(inst, cost_matrix(cost, inst.points, inst.axes))
    seq, var, _ = ils(P, kicks=2000)
    check_solution(P, seq, var)
    assert P.cost(seq, var) == pytest.approx(brute_force(P), rel=1e-9)
    # through solve_problem, patch level is handed to the exact DP
    assert solve_problem(P, "ils").total_length == pytest.approx(brute_force(P), rel=1e-12)


def test_ils_beats_greedy_on_multipatch():
    P = multipatch_problem(200)
    g = solve_problem(P, "greedy").transition_length
    d = solve_problem(P, "ils", iterations=6000).transition_length
    assert d < 0.95 * g


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("home", [False, True])
def test_held_karp_bound_is_a_lower_bound(seed, home):
    P = random_problem(8, seed, home)
    opt_air = solve_exact(P)[2] - P.L[: P.n, 0].sum()
    b = held_karp_bound(P, upper=opt_air, iterations=300)
    assert 0.0 < b.air <= opt_air + 1e-9
    assert b.total == pytest.approx(b.air + P.L[: P.n, 0].sum())


def test_held_karp_bound_is_tight_on_a_line():
    """Collinear unit strokes with gaps: the optimal tour is a 1-tree, so the bound is exact."""
    s = np.array([[3.0 * k, 0, 0] for k in range(6)])
    inst = endpoint_instance(s, s + [1.0, 0, 0])
    P = Problem.build(inst, cost_matrix(EuclideanCost(), inst.points))
    opt_air = solve_exact(P)[2] - P.L[: P.n, 0].sum()
    assert held_karp_bound(P, upper=opt_air).air == pytest.approx(opt_air, rel=1e-6)


def test_lkh_transform_with_fake_elkai(monkeypatch):
    """The big-M transform + decoding is right: a brute-force TSP in LKH's place."""
    import itertools

    def solve_problem_(params, problem):
        lines = problem.splitlines()
        i = lines.index("EDGE_WEIGHT_SECTION")
        N = int(next(x for x in lines if x.startswith("DIMENSION")).split(":")[1])
        D = np.array([[int(v) for v in row.split()] for row in lines[i + 1 : i + 1 + N]])
        assert "PRECISION = 1" in params
        best = min(
            itertools.permutations(range(1, N)),
            key=lambda p: sum(D[a, b] for a, b in zip((0, *p), (*p, 0), strict=True)),
        )
        return [1, *(k + 1 for k in best)]

    fake = types.SimpleNamespace(_elkai=types.SimpleNamespace(solve_problem=solve_problem_))
    monkeypatch.setitem(sys.modules, "elkai", fake)
    for home in (False, True):
        P = random_problem(4, 9, home)
        tour = solve_problem(P, "lkh")
        assert sorted(v.segment for v in tour.visits) == list(range(4))
        assert tour.total_length == pytest.approx(solve_exact(P)[2], rel=1e-4)


def _patch_problem(n_patches: int, seed: int) -> Problem:
    rasters = patch_grid(n_patches, seed=seed)
    cost = AirMoveCost(retract=0.05)
    inst, _ = patch_instance(rasters, cost)
    return Problem.build(inst, cost_matrix(cost, inst.points, inst.axes))


def _lk_state(P: Problem, seed: int):
    """A random tour of P and the scratch arrays the compiled local search works on."""
    import importlib

    ils_mod = importlib.import_module("stack.ttoi.solvers.ils")  # the module, not the function

    rng = np.random.default_rng(seed)
    seq = rng.permutation(P.n).astype(np.int64)
    var = (rng.integers(0, 4, P.n) % P.nvar[seq]).astype(np.int64)
    arrays = ils_mod._arrays(P)
    nb, eps, _ = ils_mod._prepare(arrays[0], arrays[5], 8, True, None, 0.3)
    nbc = np.take_along_axis(arrays[0], nb, axis=1)
    a, b = P.ent[seq, var].copy(), P.ext[seq, var].copy()
    pos = np.empty(P.n, np.int64)
    pos[seq] = np.arange(P.n)
    depth = 6
    scratch = (
        np.zeros((depth, 8), np.int64),
        np.zeros((3, nb.shape[1])),
        np.zeros((3, nb.shape[1]), np.int64),
        np.zeros(2 * depth, np.int64),
        np.zeros(2 * depth, np.int64),
    )
    return ils_mod, arrays, nb, nbc, eps, seq, var, a, b, pos, scratch, depth


@pytest.mark.parametrize("kind", ["segments", "home", "patch corners"])
@pytest.mark.parametrize("seed", range(3))
def test_lin_kernighan_move_never_lengthens_and_keeps_a_valid_tour(kind, seed):
    """_try_lk from every end vertex of random tours: the change it reports is the real
    change, never positive, and the tour still runs every segment once in a valid variant
    with consistent positions."""
    if kind == "patch corners":
        P = _patch_problem(14, seed)
    else:
        P = random_problem(40, seed, home=kind == "home")
    ils_mod, arrays, nb, nbc, eps, seq, var, a, b, pos, scratch, depth = _lk_state(P, seed)
    C, seg_of, nvar = arrays[0], arrays[5], arrays[4]
    rng_lohi = np.array([P.n, -1], np.int64)
    improved = 0
    for _ in range(3):
        for t1 in np.concatenate([a, b]).tolist():
            before = P.cost(seq, var)
            d, kept = ils_mod._try_lk(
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
                P.n,
                eps,
                rng_lohi,
                *scratch,
                depth,
                3,
                1,
                5,
            )
            after = P.cost(seq, var)
            assert d <= 0.0 and after == pytest.approx(before + d, abs=1e-9)
            improved += kept > 0
            check_solution(P, seq, var)
            assert np.array_equal(a, P.ent[seq, var]) and np.array_equal(b, P.ext[seq, var])
            assert np.array_equal(pos[seq], np.arange(P.n))
    assert improved > 0  # a random tour has improving chains


@pytest.mark.parametrize("kind", ["segments", "home", "patch corners"])
def test_block_problem_prices_every_block_tour_as_its_expansion(kind):
    """Cutting a tour into blocks: the identity order expands to the same tour, and any
    order / variant of the blocks costs exactly what its expansion costs in P."""
    from stack.ttoi.solvers.ils import block_problem, expand_blocks

    P = _patch_problem(14, 2) if kind == "patch corners" else random_problem(30, 3, kind == "home")
    rng = np.random.default_rng(0)
    seq = rng.permutation(P.n).astype(np.int64)
    var = (rng.integers(0, 4, P.n) % P.nvar[seq]).astype(np.int64)
    cuts = rng.choice(P.n, size=6, replace=False)
    Q, blocks = block_problem(P, seq, var, cuts)
    assert Q.n == 6
    s0, v0 = expand_blocks(P, seq, var, blocks, np.arange(6), np.zeros(6, np.int64))
    assert P.cost(s0, v0) == pytest.approx(P.cost(seq, var), rel=1e-12)
    assert Q.cost(np.arange(6), np.zeros(6, np.int64)) == pytest.approx(P.cost(seq, var))
    for _ in range(20):
        bs = rng.permutation(6)
        bv = rng.integers(0, 4, 6) % Q.nvar[bs]
        s, v = expand_blocks(P, seq, var, blocks, bs, bv)
        check_solution(P, s, v)
        assert P.cost(s, v) == pytest.approx(Q.cost(bs, bv), rel=1e-12)


def test_ils_kicks_are_a_count_and_the_time_limit_only_a_cap():
    P = multipatch_problem(120)
    t = solve_problem(P, "ils", seed=1, iterations=800)
    assert t.stopped_by == "iterations" and t.iterations == 800 and len(t.history) == 801
    cut = solve_problem(P, "ils", seed=1, iterations=800, time_limit=1e-6)
    assert cut.stopped_by == "time_limit" and cut.iterations < 800
    assert sorted(v.segment for v in cut.visits) == list(range(P.n))


def test_ils_with_the_lin_kernighan_moves_beats_its_3opt_at_equal_kicks():
    """Issue 22: the LK chains are what brought uniform random segments within 1 % of LKH;
    on a small uniform instance they beat the sequential 3-opt of issue 15 at equal kicks
    (mean of three seeds)."""
    from stack.ttoi.families import uniform

    ss = uniform(150, seed=3)
    inst = ss.instance()
    P = Problem.build(inst, ss.cost_matrix(inst))
    lk = np.mean([ils(P, seed=s, kicks=600)[2][-1] for s in range(3)])
    three = np.mean([ils(P, seed=s, kicks=600, lk_depth=0)[2][-1] for s in range(3)])
    assert lk < three


def test_round_shares_spend_exactly_the_kicks():
    from stack.ttoi.solvers.ils import round_shares

    assert round_shares(4375, 12, 365) == [365] * 7 + [364] * 5  # the old even split
    for kicks in (0, 1, 100, 365, 800, 9999):
        shares = round_shares(kicks, 12, 365)
        assert len(shares) == 12 and sum(shares) == kicks and min(shares) >= 0
    assert round_shares(50, 1, 365) == [50]


def test_ils_cpu_target_sets_the_kicks_and_the_count_replays_the_tour():
    """The adaptive budget is not reproducible across machines, but the count it chose is:
    passed as ``iterations`` it gives the same tour."""
    P = multipatch_problem(120)
    t = solve_problem(P, "ils", seed=2, cpu_target=0.3)
    assert t.stopped_by == "cpu_target" and t.iterations == len(t.history) - 1 > 0
    again = solve_problem(P, "ils", seed=2, iterations=t.iterations)
    assert again.stopped_by == "iterations"
    assert again.visits == t.visits and again.transition_length == t.transition_length
    more = solve_problem(P, "ils", seed=2, cpu_target=3.0)
    assert more.iterations > t.iterations  # a larger target buys more kicks
    *_, info = ils(P, seed=2, cpu_target=True, return_info=True)
    assert info["stopped_by"] == "cpu_target" and info["kicks_per_cpu_second"] > 0
    with pytest.raises(ConfigError, match="cpu_target"):
        ils(P, cpu_target=-1.0)


@pytest.mark.parametrize("home", [False, True])
def test_merge_step_keeps_the_shared_edges_and_is_never_longer(home):
    """Tour merging: the child is a valid tour, its length recomputed from scratch is the
    one reported, no longer than the better parent, and it has every air edge the two
    parents share (cut only where they differ)."""
    from stack.ttoi.solvers.ils import (
        _arrays,
        _merge_step,
        _prepare,
        _search_options,
        differing_edges,
    )

    P = random_problem(80, 5, home)
    o = _search_options()
    arrays = _arrays(P)
    ctx = _prepare(arrays[0], arrays[5], o["neighbours"], o["alpha"], None, o["accept"])
    ta, tb = (ils(P, seed=s, kicks=40, trajectories=1)[:2] for s in (1, 2))
    assert len(differing_edges(P, ta, ta)) == 0
    assert len(differing_edges(P, ta, tb)) > 4  # two short searches end apart
    (s, v), q = _merge_step(P, arrays, ctx, ta, tb, 0, o, 3)
    check_solution(P, s, v)
    assert q == len(differing_edges(P, *sorted((ta, tb), key=lambda t: P.cost(*t))))
    assert P.cost(s, v) <= min(P.cost(*ta), P.cost(*tb)) + 1e-12
    shared = np.setdiff1d(np.arange(P.n), differing_edges(P, ta, tb))
    a, b = P.ent[ta[0], ta[1]], P.ext[ta[0], ta[1]]
    kept = {frozenset(e) for e in zip(b[shared], np.roll(a, -1)[shared], strict=True)}
    ca, cb = P.ent[s, v], P.ext[s, v]
    child = {frozenset(e) for e in zip(cb, np.roll(ca, -1), strict=True)}
    assert kept <= child
    # identical parents: nothing to merge
    assert _merge_step(P, arrays, ctx, ta, ta, 0, o, 3)[1] == 0


@pytest.mark.parametrize("home", [False, True])
def test_two_merged_searches_give_valid_reproducible_tours(home):
    """``trajectories=2`` (the default from 1000 segments on, forced here on a small
    instance): a valid tour whose length is the last of the history, the same tour for
    the same seed and count, the count replaying a CPU-target run, and one search below
    the size threshold unless asked."""
    from stack.ttoi.solvers.ils import TWO_SEARCHES_FROM

    P = random_problem(120, 7, home)
    s, v, h, info = ils(P, seed=3, kicks=1500, trajectories=2, return_info=True)
    check_solution(P, s, v)
    assert P.cost(s, v) == pytest.approx(h[-1], rel=1e-12)
    assert info["iterations"] == 1500 and len(h) == 1501 and np.all(np.diff(h) <= 1e-12)
    s2, v2, _ = ils(P, seed=3, kicks=1500, trajectories=2)
    assert np.array_equal(s, s2) and np.array_equal(v, v2)
    st, vt, _, t_info = ils(P, seed=3, cpu_target=0.4, trajectories=2, return_info=True)
    assert t_info["stopped_by"] == "cpu_target"
    sr, vr, _ = ils(P, seed=3, kicks=t_info["iterations"], trajectories=2)
    assert np.array_equal(st, sr) and np.array_equal(vt, vr)
    assert P.n < TWO_SEARCHES_FROM
    one = ils(P, seed=3, kicks=1500)
    assert np.array_equal(one[0], ils(P, seed=3, kicks=1500, trajectories=1)[0])
    with pytest.raises(ConfigError, match="trajectories"):
        ils(P, trajectories=3)


@pytest.mark.parametrize("home", [False, True])
def test_short_searches_from_several_starts_give_valid_reproducible_tours(home):
    """Below ``TWO_SEARCHES_FROM`` segments the default budget first runs ``STARTS`` short
    searches from different nearest-neighbour starts and merges them: a valid tour whose
    length is the last of the history, one history entry per kick of the count, the same
    tour for the same seed, a CPU-target run replayed by its count; a count too small for
    the short searches runs the one search of before."""
    from stack.ttoi.solvers.ils import START_SHARE, STARTS, default_kicks

    P = random_problem(120, 7, home)
    s, v, h, info = ils(P, seed=3, return_info=True)
    check_solution(P, s, v)
    assert P.cost(s, v) == pytest.approx(h[-1], rel=1e-12)
    assert info["iterations"] == default_kicks(P.n) == len(h) - 1 and np.all(np.diff(h) <= 1e-12)
    s2, v2, _ = ils(P, seed=3)
    assert np.array_equal(s, s2) and np.array_equal(v, v2)
    assert not np.array_equal(ils(P, seed=3, starts=1)[2], h)  # a different search
    st, vt, _, t_info = ils(P, seed=3, cpu_target=0.4, return_info=True)
    assert t_info["stopped_by"] == "cpu_target"
    assert t_info["iterations"] > STARTS * int(START_SHARE * default_kicks(P.n)) // STARTS
    sr, vr, _ = ils(P, seed=3, kicks=t_info["iterations"])
    assert np.array_equal(st, sr) and np.array_equal(vt, vr)
    few = int(START_SHARE * default_kicks(P.n)) - STARTS  # less than the short searches need
    assert np.array_equal(ils(P, seed=3, kicks=few)[0], ils(P, seed=3, kicks=few, starts=1)[0])
    with pytest.raises(ConfigError, match="starts"):
        ils(P, starts=0)
    with pytest.raises(ConfigError, match="starts"):
        ils(P, starts=2, trajectories=2)
    with pytest.raises(ConfigError, match="start_share"):
        ils(P, start_share=1.5)
