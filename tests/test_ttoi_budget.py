"""Search budgets: the iterative solvers stop on counts, so a seed gives the same tour on any
machine; the wall-clock limit is a safety cap and says so when it decides the result."""

from __future__ import annotations

import importlib
import itertools
import types

import numpy as np
import pytest
from ttoi_helpers import random_problem, stroke_problem

from stack.errors import ConfigError
from stack.ttoi.solvers import Deadline, aco, default_iterations, solve_problem

common = importlib.import_module("stack.ttoi.solvers.common")


@pytest.fixture(scope="module")
def P():
    return stroke_problem()  # 80 strokes: ants rebuild windows, not the whole tour


def _same(a, b):
    assert a.visits == b.visits
    assert a.transition_length == b.transition_length
    np.testing.assert_array_equal(a.history, b.history)
    assert (a.stopped_by, a.iterations) == (b.stopped_by, b.iterations)


def test_same_seed_gives_identical_tour(P):
    a = solve_problem(P, "aco", seed=3, iterations=8)
    b = solve_problem(P, "aco", seed=3, iterations=8)
    _same(a, b)
    assert a.stopped_by == "iterations" and a.iterations == 8 and len(a.history) == 9


def test_result_does_not_depend_on_time_limit(P):
    # wide margins: the shared 2-core host runs at load 5-8 at times
    short = solve_problem(P, "aco", seed=1, iterations=8, time_limit=60.0)
    long = solve_problem(P, "aco", seed=1, iterations=8, time_limit=600.0)
    _same(short, long)
    assert short.stopped_by == "iterations"


def test_result_does_not_depend_on_machine_speed(P, monkeypatch):
    """A machine 1000x slower (every clock reading 10 ms later) plans the same tour."""
    fast = solve_problem(P, "aco", seed=2, iterations=6, time_limit=1e6)
    ticks = itertools.count()
    clock = types.SimpleNamespace(perf_counter=lambda: 0.01 * next(ticks))
    monkeypatch.setattr(common, "time", clock)  # the clock every Deadline reads
    slow = solve_problem(P, "aco", seed=2, iterations=6, time_limit=1e6)
    assert slow.visits == fast.visits
    np.testing.assert_array_equal(slow.history, fast.history)
    assert slow.stopped_by == "iterations"


def test_prefix_property(P):
    """A longer budget continues the same search: its history starts with the shorter one."""
    a = solve_problem(P, "aco", seed=0, iterations=4)
    b = solve_problem(P, "aco", seed=0, iterations=9)
    np.testing.assert_array_equal(b.history[:5], a.history)
    assert b.total_length <= a.total_length


def test_time_limit_cap_is_reported(P):
    t = solve_problem(P, "aco", seed=0, iterations=10**6, stall=10**9, time_limit=0.05)
    assert t.stopped_by == "time_limit"
    assert sorted(v.segment for v in t.visits) == list(range(P.n))
    assert t.iterations == len(t.history) - 1


def test_stall_stops_the_colony():
    P = random_problem(9, 11)
    t = solve_problem(P, "aco", seed=0, iterations=10**6, stall=5)
    assert t.stopped_by == "stall"
    assert t.iterations == len(t.history) - 1 >= 5
    assert np.all(t.history[-6:] == t.history[-1])  # 5 iterations without improvement


def test_tiny_instance_is_complete():
    t = solve_problem(random_problem(3, 0), "aco", seed=0)
    assert t.stopped_by == "complete" and t.iterations == 0


def test_default_budget(P):
    t = solve_problem(P, "aco", seed=0, time_limit=600.0)  # the default cap is 10.8 s wall
    assert t.stopped_by == "iterations" and t.iterations == default_iterations(P.n)
    assert default_iterations(19) == 21 and default_iterations(500) == 51
    assert default_iterations(10**6) == 60


def test_aco_keeps_its_three_tuple():
    P = random_problem(6, 1)
    seq, var, history = aco(P, seed=0, iterations=3)
    assert len(history) == 4 and sorted(seq.tolist()) == list(range(6))
    *_, info = aco(P, seed=0, iterations=3, return_info=True)
    assert info == {"iterations": 3, "stopped_by": "iterations"}


def test_ga_and_paper_aco_take_iterations():
    P = random_problem(7, 2)
    ga = solve_problem(P, "ga", seed=0, iterations=7)
    assert (ga.stopped_by, ga.iterations, len(ga.history)) == ("iterations", 7, 8)
    same = solve_problem(P, "ga", seed=0, generations=7)
    _same(ga, same)
    pa = solve_problem(P, "paper-aco", seed=0, iterations=3)
    assert (pa.stopped_by, pa.iterations, len(pa.history)) == ("iterations", 3, 3)
    with pytest.raises(ConfigError, match="not both"):
        solve_problem(P, "ga", iterations=5, generations=5)
    with pytest.raises(ConfigError, match="not both"):
        solve_problem(P, "paper-aco", iterations=5, n_max=5)


def test_ga_and_paper_aco_report_the_cap():
    P = random_problem(7, 2)
    ga = solve_problem(P, "ga", seed=0, iterations=10**7, time_limit=0.05)
    assert ga.stopped_by == "time_limit" and ga.iterations < 10**7
    pa = solve_problem(P, "paper-aco", seed=0, iterations=10**7, time_limit=0.05)
    assert pa.stopped_by == "time_limit" and 1 <= pa.iterations < 10**7


@pytest.mark.parametrize("method", ["exact", "greedy", "index"])
def test_one_shot_methods_ignore_iterations(method):
    t = solve_problem(random_problem(5, 0), method, iterations=3)
    assert t.stopped_by == "complete" and t.iterations is None


@pytest.mark.parametrize("bad", [0, -1, 2.5, True, "10"])
def test_bad_iterations(bad):
    with pytest.raises(ConfigError, match="iterations"):
        solve_problem(random_problem(4, 0), "aco", iterations=bad)


def test_deadline_records_whether_it_was_hit():
    d = Deadline(None)
    assert not d.over() and not d.hit
    d = Deadline(1e-9)
    while not d.over():
        pass
    assert d.hit and d.over()


def test_aco_time_limit_starts_after_the_compiled_first_descent(monkeypatch):
    """A fresh environment compiles the repair's kernels in the first descent (~30 s here):
    that is not search time, so the safety cap must not end the colony for it."""
    import time

    ils = importlib.import_module("stack.ttoi.solvers.ils")
    first = [True]
    call = ils.Descent.__call__

    def slow_first(self, *args):
        if first[0]:
            first[0] = False
            time.sleep(0.3)  # stands in for the compile
        return call(self, *args)

    monkeypatch.setattr(ils.Descent, "__call__", slow_first)
    P = random_problem(20, 3)
    t = solve_problem(P, "aco", seed=0, iterations=3, time_limit=0.2)
    assert t.stopped_by == "iterations" and t.iterations == 3
