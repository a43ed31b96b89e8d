"""Trajectory integration (TTOI, reference §2-3): order trajectories into the shortest tour.

Each trajectory - a stroke, or a whole patch raster - is an edge of an undirected graph
whose end vertices are gun positions; the gun runs every edge once in either direction
(a raster: from any corner) and the air moves between them are as short as possible.

Typical use (all lengths in metres)::

    from stack import ttoi
    tour = ttoi.order_strokes(strokes, retract=0.05)           # stroke granularity
    path = ttoi.gun_path(strokes, tour, retract=0.05, step=0.01)

    tour = ttoi.order_patches(rasters)                           # one edge per patch
    flat, stroke_tour = ttoi.expand_patch_tour(rasters, tour)
    path = ttoi.gun_path(flat, stroke_tour)

Solvers: ``ils`` (default), ``aco``, ``paper-aco``, ``exact``, ``greedy``, ``ga``, ``index``,
``lkh`` (optional elkai) - see :data:`METHODS`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from stack.ttoi.costs import AirMoveCost, EuclideanCost, TransitionCost, cost_matrix
from stack.ttoi.graph import (
    Instance,
    Tour,
    Visit,
    endpoint_instance,
    patch_instance,
    stroke_instance,
)
from stack.ttoi.gunpath import expand_patch_tour, gun_path
from stack.ttoi.robot_time import RobotTimeCost, move_time
from stack.ttoi.solvers import METHODS, Problem, solve_problem


def solve(
    instance: Instance,
    cost=None,
    method: str = "ils",
    *,
    seed: int = 0,
    time_limit: float | None = None,
    iterations: int | None = None,
    **options,
) -> Tour:
    """Order the segments of ``instance``.

    ``cost``: a TransitionCost / callable ``(points, axes) -> (M, M)``, or a precomputed
    (M, M) matrix; default :class:`AirMoveCost` with 50 mm retract.  Tour lengths are in
    the cost's unit.  ``iterations`` is the iterative methods' search budget and
    ``time_limit`` (s) only a wall-clock safety cap - see :func:`solve_problem`; with a
    fixed ``seed`` the tour is reproducible unless ``Tour.stopped_by == "time_limit"``.
    """
    if isinstance(cost, np.ndarray):
        C = cost_matrix(lambda p, a: cost, instance.points, instance.axes)
    else:
        C = cost_matrix(cost or AirMoveCost(), instance.points, instance.axes)
    P = Problem.build(instance, C)
    return solve_problem(
        P, method, seed=seed, time_limit=time_limit, iterations=iterations, **options
    )


def order_strokes(
    strokes: Sequence,
    *,
    method: str = "ils",
    cost: TransitionCost | None = None,
    retract: float = 0.05,
    obstacle=None,
    home: Sequence[float] | None = None,
    seed: int = 0,
    time_limit: float | None = None,
    iterations: int | None = None,
    **options,
) -> Tour:
    """Stroke granularity: every :class:`stack.surface.raster.Stroke` is an edge, either direction.

    Default cost: air move with ``retract`` (m) along the stroke-end normals, around
    ``obstacle`` (a trimesh.Trimesh, e.g. the workpiece) if given.
    """
    inst = stroke_instance(strokes, home=home)
    cost = cost or AirMoveCost(retract=retract, obstacle=obstacle)
    return solve(
        inst, cost, method, seed=seed, time_limit=time_limit, iterations=iterations, **options
    )


def order_patches(
    rasters: Sequence[Sequence],
    *,
    method: str = "ils",
    cost: TransitionCost | None = None,
    retract: float = 0.05,
    obstacle=None,
    home: Sequence[float] | None = None,
    any_corner: bool = True,
    seed: int = 0,
    time_limit: float | None = None,
    iterations: int | None = None,
    **options,
) -> Tour:
    """Patch granularity (the paper's): each raster (list of strokes) is one edge.

    With ``any_corner`` (default) the solver may enter a raster at any of its four
    corners (``Visit.reversed`` / ``Visit.mirrored``); ``any_corner=False`` is the paper's
    model (fixed corner, either direction).  Expand with :func:`expand_patch_tour`.
    """
    cost = cost or AirMoveCost(retract=retract, obstacle=obstacle)
    inst, _ = patch_instance(rasters, cost, any_corner=any_corner, home=home)
    return solve(
        inst, cost, method, seed=seed, time_limit=time_limit, iterations=iterations, **options
    )


__all__ = [
    "METHODS",
    "AirMoveCost",
    "EuclideanCost",
    "RobotTimeCost",
    "Instance",
    "Problem",
    "Tour",
    "TransitionCost",
    "Visit",
    "cost_matrix",
    "endpoint_instance",
    "expand_patch_tour",
    "gun_path",
    "move_time",
    "order_patches",
    "order_strokes",
    "patch_instance",
    "solve",
    "solve_problem",
    "stroke_instance",
]
