"""Tour -> GunPath: air moves between strokes, patch-tour expansion, public API."""

from __future__ import annotations

import numpy as np
import pytest
from ttoi_helpers import make_stroke, patch_grid

from stack.errors import ConfigError
from stack.surface.raster import GunPath
from stack.ttoi import Tour, Visit, expand_patch_tour, gun_path, order_patches, order_strokes


def _strokes():
    return [
        make_stroke([0, 0, 0.1], [0.5, 0, 0.1], index=0),
        make_stroke([0, 0.3, 0.1], [0.5, 0.3, 0.1], index=1),
        make_stroke([0, 0.15, 0.1], [0.5, 0.15, 0.1], index=2),
    ]


def test_order_strokes_and_gun_path():
    strokes = _strokes()
    tour = order_strokes(strokes, retract=0.05, method="exact")
    assert [v.segment for v in tour.visits] in ([0, 2, 1], [0, 1, 2][::-1], [1, 2, 0], [2, 0, 1])
    path = gun_path(strokes, tour, retract=0.05, step=0.01)
    assert isinstance(path, GunPath)
    air = path.stroke_id == -1
    assert air.any()
    assert not path.valve_on[air].any() and np.isnan(path.speed_m_s[air]).all()
    assert np.isfinite(path.speed_m_s[~air]).all()
    # every stroke appears once, contiguous, in tour order and direction
    ids = [
        k for i, k in enumerate(path.stroke_id) if k >= 0 and (i == 0 or path.stroke_id[i - 1] != k)
    ]
    assert ids == [v.segment for v in tour.visits]
    for v in tour.visits:
        pts = path.points[path.stroke_id == v.segment]
        ref = strokes[v.segment].points[::-1] if v.reversed else strokes[v.segment].points
        np.testing.assert_allclose(pts, ref)
    steps = np.linalg.norm(np.diff(path.points, axis=0), axis=1)
    assert steps.max() <= 0.01 + 1e-9
    np.testing.assert_allclose(np.linalg.norm(path.axes, axis=1), 1.0)
    # retract: the air move rises 50 mm above the stroke end (axis = -z)
    assert path.points[air, 2].max() == pytest.approx(0.15)
    # flown length = tour length minus the closing move (no home: path is open)
    last, first = tour.visits[-1], tour.visits[0]
    flown = steps.sum()
    assert flown < tour.total_length
    assert flown == pytest.approx(tour.total_length - _closing(strokes, last, first), rel=1e-9)


def _closing(strokes, last, first):
    e = strokes[last.segment].points[0 if last.reversed else -1]
    s = strokes[first.segment].points[-1 if first.reversed else 0]
    return 0.1 + np.linalg.norm((e + [0, 0, 0.05]) - (s + [0, 0, 0.05]))


def test_gun_path_with_home_is_closed():
    strokes = _strokes()
    home = [0.25, 0.15, 0.8]
    tour = order_strokes(strokes, home=home, method="exact")
    path = gun_path(strokes, tour, home=home)
    np.testing.assert_allclose(path.points[0], home)
    np.testing.assert_allclose(path.points[-1], home)
    flown = np.linalg.norm(np.diff(path.points, axis=0), axis=1).sum()
    assert flown == pytest.approx(tour.total_length, rel=1e-9)


def test_gun_path_rejects_bad_tour():
    strokes = _strokes()
    bad = Tour((Visit(0, False), Visit(0, True), Visit(1, False)), 0.0, 0.0)
    with pytest.raises(ConfigError):
        gun_path(strokes, bad)
    with pytest.raises(ConfigError):
        gun_path(strokes, order_strokes(strokes, method="greedy"), step=0)


def test_patch_tour_expands_to_strokes():
    rasters = patch_grid(5, seed=1, strokes=3)
    tour = order_patches(rasters, method="exact", retract=0.05)
    assert sorted(v.segment for v in tour.visits) == list(range(5))
    flat, stour = expand_patch_tour(rasters, tour)
    assert len(flat) == 15 and len({id(s) for s in flat}) == 15
    path = gun_path(flat, stour, retract=0.05)
    steps = np.linalg.norm(np.diff(path.points, axis=0), axis=1)
    # flown = raster strokes + links + patch moves = tour total minus the closing move
    assert steps.sum() < tour.total_length
    assert stour.total_length == pytest.approx(tour.total_length)
    # within a patch, consecutive strokes are neighbours (boustrophedon, no long link)
    ends = [flat[v.segment].points[0 if v.reversed else -1] for v in stour.visits]
    starts = [flat[v.segment].points[-1 if v.reversed else 0] for v in stour.visits]
    same_patch = [flat[i].patch == flat[i + 1].patch for i in range(14)]
    links = [np.linalg.norm(starts[i + 1] - ends[i]) for i in range(14)]
    assert max(link for link, s in zip(links, same_patch, strict=True) if s) < 0.2
    # the optimum with free corners is never worse than the paper's fixed corner
    fixed = order_patches(rasters, method="exact", retract=0.05, any_corner=False)
    assert tour.total_length <= fixed.total_length + 1e-12


def test_patch_tour_expansion_keeps_the_stop_reason():
    rasters = patch_grid(5, seed=1, strokes=3)
    tour = order_patches(rasters, method="aco", retract=0.05, iterations=4, seed=2)
    assert (tour.stopped_by, tour.iterations) == ("iterations", 4)
    _, stour = expand_patch_tour(rasters, tour)
    assert (stour.stopped_by, stour.iterations) == ("iterations", 4)
