"""TTOI instance model and transition costs (retract / detour / Floyd-Warshall)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from ttoi_helpers import make_stroke, raster_patch

from stack.errors import ConfigError
from stack.ttoi import (
    AirMoveCost,
    EuclideanCost,
    cost_matrix,
    endpoint_instance,
    patch_instance,
    stroke_instance,
)
from stack.ttoi.costs import segments_blocked
from stack.ttoi.graph import raster_variant


def test_endpoint_instance_rejects_bad_segments():
    s = np.array([[0, 0, 0], [1, 0, 0.0]])
    with pytest.raises(ConfigError, match="zero length"):
        endpoint_instance(s, s)
    with pytest.raises(ConfigError, match="duplicates"):
        endpoint_instance(np.array([[0, 0, 0], [1, 1, 1.0]]), np.array([[1, 1, 1], [0, 0, 0.0]]))
    with pytest.raises(ConfigError, match="finite"):
        endpoint_instance(np.array([[np.nan, 0, 0]]), np.array([[1, 0, 0.0]]))
    with pytest.raises(ConfigError, match="no strokes"):
        stroke_instance([])


def test_air_move_cost_is_retract_move_approach():
    a = make_stroke([0, 0, 0.1], [1, 0, 0.1], normal=(0, 0, 1))
    b = make_stroke([0, 1, 0.1], [0, 1, 0.6], normal=(1, 0, 0))
    inst = stroke_instance([a, b])
    C = cost_matrix(AirMoveCost(retract=0.05), inst.points, inst.axes)
    # end of a (1,0,0.1) retract +z; start of b (0,1,0.1) retract +x
    qa, qb = np.array([1, 0, 0.15]), np.array([0.05, 1, 0.1])
    assert C[1, 2] == pytest.approx(0.1 + np.linalg.norm(qa - qb))
    np.testing.assert_allclose(C, C.T)
    assert np.all(np.diag(C) == 0)


def test_cost_matrix_validates():
    pts = np.zeros((3, 3))
    with pytest.raises(ConfigError, match="symmetric"):
        cost_matrix(lambda p, a: np.triu(np.ones((3, 3))), pts)
    with pytest.raises(ConfigError, match="shape"):
        cost_matrix(lambda p, a: np.ones((2, 2)), pts)
    with pytest.raises(ConfigError, match="finite"):
        cost_matrix(lambda p, a: np.full((3, 3), np.nan), pts)


def test_segments_blocked_by_box():
    box = trimesh.creation.box(extents=[1, 1, 1])
    a = np.array([[-1, 0, 0], [-1, 0, 0], [-1, 0, 0]], float)
    b = np.array([[1, 0, 0], [-1, 2, 0], [-0.6, 0, 0]], float)
    np.testing.assert_array_equal(segments_blocked(a, b, box.vertices, box.faces), [1, 0, 0])


def test_detour_around_part_and_floyd_equals_dijkstra():
    box = trimesh.creation.box(extents=[1.0, 1.0, 1.0])
    # strokes on opposite faces (x = -0.5 and x = +0.5), gun 0.1 m off the surface
    a = make_stroke([-0.6, -0.3, 0], [-0.6, 0.3, 0], normal=(-1, 0, 0))
    b = make_stroke([0.6, -0.3, 0], [0.6, 0.3, 0], normal=(1, 0, 0))
    inst = stroke_instance([a, b])
    straight = cost_matrix(AirMoveCost(retract=0.05), inst.points, inst.axes)
    fw = cost_matrix(AirMoveCost(0.05, obstacle=box, fw_max=10**6), inst.points, inst.axes)
    dj = cost_matrix(AirMoveCost(0.05, obstacle=box, fw_max=0), inst.points, inst.axes)
    np.testing.assert_allclose(fw, dj, rtol=1e-12)
    assert fw[0, 2] > straight[0, 2] + 0.1  # had to go around
    # a detour can never beat going over the top of the box: >= 2 * hypot(.65, .5)
    assert fw[0, 2] >= 0.1 + 2 * np.hypot(0.65, 0.5) - 1e-9
    # the polyline really avoids the part and has the same length as the cost
    mover = AirMoveCost(0.05, obstacle=box)
    poly = mover.polyline(a.points[0], a.axes[0], b.points[0], b.axes[0])
    assert not segments_blocked(poly[:-1], poly[1:], box.vertices, box.faces).any()
    assert np.linalg.norm(np.diff(poly, axis=0), axis=1).sum() == pytest.approx(fw[0, 2])


def test_euclidean_cost():
    p = np.array([[0, 0, 0], [3, 4, 0.0]])
    assert EuclideanCost().matrix(p)[0, 1] == pytest.approx(5.0)


def test_patch_corners_match_raster_variants():
    r = raster_patch([0, 0, 0], 0.4, 0.3, 3)  # stored all left-to-right
    cost = AirMoveCost(retract=0.0)
    inst, zz = patch_instance([r], cost)
    assert inst.nvariants[0] == 4
    for v in range(4):
        run = raster_variant(zz[0], v)
        np.testing.assert_allclose(inst.points[inst.entry[0, v]], run[0].points[0])
        np.testing.assert_allclose(inst.points[inst.exit[0, v]], run[-1].points[-1])
        L = sum(s.length_m for s in run) + sum(
            np.linalg.norm(run[i + 1].points[0] - run[i].points[-1]) for i in range(len(run) - 1)
        )
        assert inst.length[0, v] == pytest.approx(L)
    # boustrophedon: the zig-zag links are the stroke spacing, not the stroke length
    assert inst.length[0, 0] == pytest.approx(3 * 0.4 + 2 * 0.1, abs=0.011)
    fixed, _ = patch_instance([r], cost, any_corner=False)
    assert fixed.nvariants[0] == 2 and fixed.n_vertices == 2
