"""TTOI solvers behind one interface: :func:`solve_problem` picks one by name."""

from __future__ import annotations

import time

import numpy as np

from stack.errors import ConfigError
from stack.ttoi.graph import Tour
from stack.ttoi.solvers.aco import (
    aco,
    check_iterations,
    default_iterations,
    default_stall,
    default_time_limit,
)
from stack.ttoi.solvers.baselines import genetic, greedy, index_order
from stack.ttoi.solvers.common import STOP_REASONS, Deadline, LocalSearch, Problem
from stack.ttoi.solvers.exact import MAX_SEGMENTS, solve_exact
from stack.ttoi.solvers.ils import default_kicks, ils
from stack.ttoi.solvers.lkh import solve_lkh
from stack.ttoi.solvers.paper_aco import paper_aco

#: ils hands instances with at most this many free segments to the exact DP (patch level)
ILS_EXACT_UP_TO = 12

#: method name -> one-line description (CLI help and docs)
METHODS: dict[str, str] = {
    "ils": "iterated 2-opt/3-opt/Or-opt local search in numba (default; exact DP up to"
    f" {ILS_EXACT_UP_TO} segments)",
    "aco": "MAX-MIN ant colony + 2-opt/Or-opt with flips",
    "paper-aco": "the paper's ant system: one ant per vertex, NVV/VV/NVE/VE, a=1 b=5 r=0.5",
    "exact": f"dynamic programming over subsets with variant (<= {MAX_SEGMENTS} segments)",
    "greedy": "nearest neighbour from the start",
    "ga": "genetic algorithm: order crossover + direction mutation (paper refs [5, 6])",
    "index": "non-optimised: index order, strokes boustrophedon",
    "lkh": "LKH-3 through the optional package elkai",
}


def solve_problem(
    P: Problem,
    method: str = "ils",
    *,
    seed: int = 0,
    time_limit: float | None = None,
    iterations: int | None = None,
    **options,
) -> Tour:
    """Run one solver on a compiled problem; returns a :class:`Tour` in the cost's units.

    The iterative methods stop on *counts*, so the same seed gives the same tour on any
    machine: ``iterations`` is ils' kicks (default :func:`default_kicks`), aco's iteration
    budget (default :func:`default_iterations`; it also stops after ``stall`` iterations
    without improvement), ga's ``generations`` (default 500) and paper-aco's ``n_max``
    (default 100); the one-shot methods ignore it.  ``time_limit`` (s) is only a
    wall-clock safety cap for ils, aco, paper-aco and ga (ils and aco:
    :func:`default_time_limit` when None, several times what the default budget needs;
    ils looks at it between its rounds, from the end of the first; the others are
    uncapped);
    ``Tour.stopped_by == "time_limit"`` tells that it cut the search short and the tour
    then depends on machine load.  ``options`` go to the solver function (ils:
    ``cpu_target=S`` for a CPU-seconds budget instead of the kick count;
    ``stopped_by == "cpu_target"`` and ``iterations`` the count it chose, which replays
    the tour).
    """
    if method not in METHODS:
        raise ConfigError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if time_limit is not None and not (np.isfinite(time_limit) and time_limit > 0):
        raise ConfigError(f"time limit must be > 0 s, got {time_limit}")
    if iterations is not None:
        iterations = check_iterations(iterations)
    t0 = time.perf_counter()
    history, info = None, {"iterations": None, "stopped_by": "complete"}
    if method == "ils":
        if P.n - 1 <= ILS_EXACT_UP_TO:
            seq, var, best = solve_exact(P)
            history = [best]
        else:
            cap = default_time_limit(P.n) if time_limit is None else time_limit
            seq, var, history, info = ils(
                P, seed=seed, kicks=iterations, return_info=True, time_limit=cap, **options
            )
    elif method == "aco":
        seq, var, history, info = aco(
            P, seed=seed, time_limit=time_limit, iterations=iterations, return_info=True,
            **options,
        )  # fmt: skip
    elif method == "paper-aco":
        _budget(options, "n_max", iterations)
        res = paper_aco(P, seed=seed, deadline=Deadline(time_limit), **options)
        seq, var, history = res.seq, res.var, res.best_per_iteration
        info = {"iterations": len(history), "stopped_by": res.stopped_by}
    elif method == "exact":
        seq, var, _ = solve_exact(P)
    elif method == "greedy":
        seq, var = greedy(P)
    elif method == "ga":
        _budget(options, "generations", iterations)
        seq, var, history, info = genetic(
            P, seed=seed, deadline=Deadline(time_limit), return_info=True, **options
        )
    elif method == "index":
        seq, var = index_order(P)
    else:
        seq, var = solve_lkh(P, **options)
    return P.tour(
        seq,
        var,
        method,
        time.perf_counter() - t0,
        history,
        stopped_by=info["stopped_by"],
        iterations=info["iterations"],
    )


def _budget(options: dict, name: str, iterations: int | None) -> None:
    """Map the generic ``iterations`` onto the solver's own budget keyword."""
    if iterations is None:
        return
    if name in options:
        raise ConfigError(f"give either iterations or {name}, not both")
    options[name] = iterations


__all__ = [
    "METHODS",
    "STOP_REASONS",
    "Deadline",
    "LocalSearch",
    "Problem",
    "aco",
    "default_iterations",
    "default_kicks",
    "default_stall",
    "default_time_limit",
    "genetic",
    "greedy",
    "ils",
    "index_order",
    "paper_aco",
    "solve_exact",
    "solve_lkh",
    "solve_problem",
]
