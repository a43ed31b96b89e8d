"""TTOI solvers: optimality of the DP, validity and quality of every method."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from ttoi_helpers import brute_force, patch_grid, random_problem, stroke_problem

from stack.errors import ConfigError, SprayStackError
from stack.ttoi import AirMoveCost, cost_matrix, patch_instance
from stack.ttoi.solvers import METHODS, Problem, default_iterations, solve_problem
from stack.ttoi.solvers.exact import MAX_SEGMENTS, solve_exact
from stack.ttoi.solvers.paper_aco import paper_aco

SOLVERS = [m for m in METHODS if m != "lkh"]
# deterministic search budgets for the iterative methods (aco: iterations, ga: generations,
# paper-aco: N_max); the wall-clock cap is far away so it never decides a result
BUDGET = {"aco": 20, "ga": 60, "paper-aco": 20}
CAP_S = 60.0


def _recompute(P: Problem, tour) -> float:
    seq = [P.fixed] if P.fixed >= P.n_real else []
    var = [0] * len(seq)
    for v in tour.visits:
        seq.append(v.segment)
        var.append(v.variant)
    return P.cost(np.array(seq), np.array(var))


@pytest.mark.parametrize("home", [False, True])
@pytest.mark.parametrize("n,seed", [(1, 0), (2, 1), (3, 2), (4, 3), (5, 4), (6, 5)])
def test_exact_equals_brute_force(n, seed, home):
    P = random_problem(n, seed, home)
    _, _, length = solve_exact(P)
    assert length == pytest.approx(brute_force(P), rel=1e-12)
    tour = solve_problem(P, "exact")
    assert tour.total_length == pytest.approx(length, rel=1e-12)


def test_exact_with_free_corners_equals_brute_force():
    rasters = patch_grid(4, seed=3)
    cost = AirMoveCost(retract=0.05)
    inst, _ = patch_instance(rasters, cost)
    P = Problem.build(inst, cost_matrix(cost, inst.points, inst.axes))
    assert list(P.nvar) == [4, 4, 4, 4]
    assert solve_problem(P, "exact").total_length == pytest.approx(brute_force(P), rel=1e-12)


def test_free_corner_never_worse_than_fixed_corner():
    rasters = patch_grid(5, seed=7, strokes=3)  # odd stroke count: corners really differ
    cost = AirMoveCost(retract=0.05)
    free, fixed = (
        solve_problem(Problem.build(i, cost_matrix(cost, i.points, i.axes)), "exact").total_length
        for i in (patch_instance(rasters, cost, any_corner=a)[0] for a in (True, False))
    )
    assert free <= fixed + 1e-12


def test_exact_rejects_large_instances():
    P = random_problem(MAX_SEGMENTS + 2, 0)
    with pytest.raises(ConfigError, match="at most"):
        solve_problem(P, "exact")


@pytest.mark.parametrize("method", SOLVERS)
@pytest.mark.parametrize("home", [False, True])
def test_every_solver_returns_valid_tour(method, home):
    P = random_problem(9, 11, home)
    tour = solve_problem(P, method, seed=1, time_limit=CAP_S, iterations=BUDGET.get(method))
    assert tour.stopped_by != "time_limit"
    assert sorted(v.segment for v in tour.visits) == list(range(9))
    assert tour.total_length == pytest.approx(_recompute(P, tour), rel=1e-12)
    assert tour.segment_length == pytest.approx(P.L[: P.n_real, 0].sum(), rel=1e-12)
    opt = solve_exact(P)[2]
    assert tour.total_length >= opt - 1e-9
    if method in ("aco", "exact"):
        assert tour.total_length == pytest.approx(opt, rel=1e-9)


@pytest.mark.parametrize("method", SOLVERS)
def test_every_solver_on_patch_corners(method):
    rasters = patch_grid(6, seed=2, strokes=3)
    cost = AirMoveCost(retract=0.05)
    inst, _ = patch_instance(rasters, cost)
    P = Problem.build(inst, cost_matrix(cost, inst.points, inst.axes))
    tour = solve_problem(P, method, seed=0, time_limit=CAP_S, iterations=BUDGET.get(method))
    assert tour.stopped_by != "time_limit"
    assert sorted(v.segment for v in tour.visits) == list(range(6))
    assert tour.total_length == pytest.approx(_recompute(P, tour), rel=1e-12)


def test_paper_aco_is_seeded_and_faithful():
    P = random_problem(5, 21)
    r1 = paper_aco(P, seed=3)
    r2 = paper_aco(P, seed=3)
    np.testing.assert_array_equal(r1.best_per_iteration, r2.best_per_iteration)
    np.testing.assert_array_equal(r1.seq, r2.seq)
    h = r1.best_per_iteration
    assert len(h) == 100  # N_max
    assert np.all(np.diff(h) <= 1e-12)  # best-so-far curve is monotone (paper Fig. 3)
    ants = r1.ants
    m = 10  # 5 edges -> 10 vertices -> 10 ants
    assert ants.NVV.shape == (m, m) and not ants.NVV.any()
    assert not ants.NVE.any()
    for k in range(m):
        assert sorted(ants.VV[k]) == list(range(m))
        assert sorted(ants.VE[k]) == list(range(5))
        assert ants.VV[k, 0] == k  # one ant starts at every vertex
    assert r1.length == pytest.approx(solve_exact(P)[2], rel=1e-9)  # 5 edges: finds optimum
    assert r1.length == pytest.approx(P.cost(r1.seq, r1.var), rel=1e-12)


def test_paper_aco_ant_lengths_are_tour_lengths():
    P = random_problem(6, 4)
    res = paper_aco(P, seed=0, n_max=3)
    assert np.all(res.ants.TL >= res.length - 1e-12)
    assert len(res.iteration_mean) == 3


def test_default_beats_greedy_and_index():
    P = stroke_problem()
    default = solve_problem(P, "aco")  # the default iteration budget; default safety cap
    assert default.stopped_by in ("iterations", "stall")
    assert default.iterations == default_iterations(P.n) == len(default.history) - 1
    greedy = solve_problem(P, "greedy")
    index = solve_problem(P, "index")
    assert default.transition_length < greedy.transition_length - 1e-9
    assert default.transition_length < index.transition_length
    assert len(default.history) >= 1 and np.all(np.diff(default.history) <= 1e-12)
    assert greedy.stopped_by == index.stopped_by == "complete" and greedy.iterations is None


def test_ga_is_seeded():
    P = random_problem(8, 2)
    a = solve_problem(P, "ga", seed=4, generations=60).history
    b = solve_problem(P, "ga", seed=4, generations=60).history
    assert len(a) == 61
    np.testing.assert_array_equal(a, b)


def test_bad_method_and_time_limit():
    P = random_problem(3, 0)
    with pytest.raises(ConfigError):
        solve_problem(P, "nope")
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ConfigError):
            solve_problem(P, "aco", time_limit=bad)


def test_lkh_without_elkai_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "elkai", None)
    with pytest.raises(SprayStackError, match="elkai"):
        solve_problem(random_problem(4, 0), "lkh")
