"""Coating prediction: flat-plate agreement with the 1-D optimiser, corrections, occlusion."""

import numpy as np
import pytest
import trimesh

from stack.deposition import EllipticalBetaModel, ParabolicModel, optimise_overlap
from stack.errors import ConfigError
from stack.surface.coating import (
    SprayProgram,
    ThicknessStats,
    even_surface_samples,
    footprint_rate,
    predict_thickness,
)


def plate_mesh(size=(1.0, 0.6), step=0.005):
    xs = np.arange(0.0, size[0] + 1e-9, step)
    ys = np.arange(0.0, size[1] + 1e-9, step)
    x, y = np.meshgrid(xs, ys, indexing="ij")
    v = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    nu, nv = len(xs), len(ys)
    i, j = np.meshgrid(np.arange(nu - 1), np.arange(nv - 1), indexing="ij")
    a = (i * nv + j).ravel()
    f = np.concatenate([np.c_[a, a + nv, a + nv + 1], np.c_[a, a + nv + 1, a + 1]])
    return trimesh.Trimesh(v, f, process=False)


def raster_program(spacing, speed, width=0.6, length=1.0, standoff=0.1, reach=0.07):
    rows = []
    for k, y in enumerate(np.arange(-spacing / 2, width + spacing, spacing)):
        x = np.arange(-0.2, length + 0.2001, 0.01)
        x = x[::-1] if k % 2 else x
        rows.append((np.c_[x, np.full_like(x, y), np.full_like(x, standoff)], x))
    pos = np.vstack([r[0] for r in rows])
    valve = np.concatenate([(x > -reach) & (x < length + reach) for _, x in rows])
    ends = np.cumsum([len(r[1]) for r in rows]) - 1
    valve[ends] = False
    axes = np.tile([0.0, 0.0, -1.0], (len(pos), 1))
    return SprayProgram.from_speeds(pos, axes, np.full(len(pos), speed), valve)


def test_flat_plate_agrees_with_the_1d_optimiser():
    model = ParabolicModel.paper()
    opt = optimise_overlap(model)
    mesh = plate_mesh()
    program = raster_program(opt.spacing_m, opt.speed_m_s)
    normals = np.tile([0.0, 0.0, 1.0], (len(mesh.vertices), 1))
    film = predict_thickness(model, program, mesh.vertices, normals, mesh)
    v = mesh.vertices
    inner = (v[:, 0] > 0.15) & (v[:, 0] < 0.85) & (v[:, 1] > 0.1) & (v[:, 1] < 0.5)
    stats = ThicknessStats.of(film[inner], 50.0, 10.0)
    assert stats.mean == pytest.approx(opt.thickness_mean_um, abs=0.1)
    assert stats.min == pytest.approx(opt.thickness_min_um, abs=0.15)
    assert stats.max == pytest.approx(opt.thickness_max_um, abs=0.15)
    assert stats.std == pytest.approx(opt.thickness_std_um, abs=0.05)


def test_single_pass_matches_stripe_profile():
    model = ParabolicModel.paper()
    x = np.arange(-0.3, 0.3001, 0.002)
    program = SprayProgram.from_speeds(
        np.c_[x, np.zeros_like(x), np.full_like(x, 0.1)],
        np.tile([0, 0, -1.0], (len(x), 1)),
        np.full(len(x), 0.3),
        np.ones(len(x), bool),
    )
    y = np.linspace(-0.07, 0.07, 29)
    pts = np.c_[np.zeros_like(y), y, np.zeros_like(y)]
    film = predict_thickness(model, program, pts, np.tile([0, 0, 1.0], (len(y), 1)))
    assert np.allclose(film, model.stripe_um(y, 0.3), atol=0.02 * model.stripe_um(0.0, 0.3))


def test_standoff_and_incidence_corrections():
    model = ParabolicModel.paper()
    axis = np.array([[0.0, 0.0, -1.0]])
    along = np.array([[1.0, 0.0, 0.0]])
    up = np.array([[0.0, 0.0, 1.0]])
    gun = np.array([[0.0, 0.0, 0.1]])
    base = footprint_rate(model, np.zeros((1, 3)), up, gun, axis, along)[0]
    assert base == pytest.approx(240.0)
    # twice the standoff: a quarter of the rate on the axis, footprint twice as wide
    far = footprint_rate(model, np.zeros((1, 3)), up, gun * 2, axis, along)[0]
    assert far == pytest.approx(60.0)
    wide = footprint_rate(model, np.array([[0.1, 0, 0]]), up, gun * 2, axis, along)[0]
    assert wide > 0 and footprint_rate(model, np.array([[0.1, 0, 0]]), up, gun, axis, along)[0] == 0
    # surface tilted by 60 deg about the axis point: rate × cos 60
    tilted = np.array([[np.sin(np.pi / 3), 0.0, np.cos(np.pi / 3)]])
    assert footprint_rate(model, np.zeros((1, 3)), tilted, gun, axis, along)[0] == pytest.approx(
        120.0
    )
    # facing away: nothing
    assert footprint_rate(model, np.zeros((1, 3)), -up, gun, axis, along)[0] == 0.0


def test_elliptical_footprint_follows_stroke_direction():
    model = EllipticalBetaModel(across_radius_m=0.09, along_radius_m=0.03)
    axis = np.array([[0.0, 0.0, -1.0]])
    gun = np.array([[0.0, 0.0, 0.1]])
    up = np.array([[0.0, 0.0, 1.0]])
    p = np.array([[0.0, 0.06, 0.0]])
    # moving along x, y is across: inside the 90 mm half-width
    assert footprint_rate(model, p, up, gun, axis, np.array([[1.0, 0, 0]]))[0] > 0
    # moving along y, y is along: outside the 30 mm half-length
    assert footprint_rate(model, p, up, gun, axis, np.array([[0, 1.0, 0]]))[0] == 0


def test_occluded_points_get_no_paint():
    model = ParabolicModel.paper()
    floor = plate_mesh((0.4, 0.4), 0.01)
    floor.apply_translation([-0.2, -0.2, 0.0])
    shield = trimesh.creation.box([0.3, 0.3, 0.005])
    shield.apply_translation([0.0, 0.0, 0.05])
    scene = trimesh.util.concatenate([floor, shield])
    x = np.arange(-0.1, 0.1001, 0.004)
    program = SprayProgram.from_speeds(
        np.c_[x, np.zeros_like(x), np.full_like(x, 0.1)],
        np.tile([0, 0, -1.0], (len(x), 1)),
        np.full(len(x), 0.3),
        np.ones(len(x), bool),
    )
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 0.01, 0.0]])
    normals = np.tile([0, 0, 1.0], (2, 1))
    free = predict_thickness(model, program, pts, normals)
    shadowed = predict_thickness(model, program, pts, normals, scene)
    assert free.min() > 10.0
    assert np.all(shadowed == 0.0)


def test_program_validation():
    with pytest.raises(ConfigError, match="speed must be > 0"):
        SprayProgram.from_speeds(
            np.zeros((3, 3)),
            np.tile([0, 0, -1.0], (3, 1)),
            np.array([0.3, 0.0, 0.3]),
            np.ones(3, bool),
        )
    with pytest.raises(ConfigError, match="non-decreasing"):
        SprayProgram.from_samples(
            np.zeros((3, 3)),
            np.tile([0, 0, -1.0], (3, 1)),
            np.array([0.0, 0.2, 0.1]),
            np.ones(3, bool),
        )


def test_spray_time_and_timed_program_agree():
    x = np.linspace(0, 1.0, 101)
    pos = np.c_[x, np.zeros_like(x), np.full_like(x, 0.1)]
    axes = np.tile([0, 0, -1.0], (len(x), 1))
    by_speed = SprayProgram.from_speeds(pos, axes, np.full(len(x), 0.25), np.ones(len(x), bool))
    by_time = SprayProgram.from_samples(pos, axes, x / 0.25, np.ones(len(x), bool))
    assert by_speed.spray_time_s == pytest.approx(4.0)
    pts = np.c_[np.linspace(0.2, 0.8, 7), np.zeros(7), np.zeros(7)]
    n = np.tile([0, 0, 1.0], (7, 1))
    model = ParabolicModel.paper()
    assert np.allclose(
        predict_thickness(model, by_speed, pts, n), predict_thickness(model, by_time, pts, n)
    )


def test_even_samples_cover_the_plate():
    mesh = plate_mesh((1.0, 0.6), 0.02)
    normals = np.tile([0.0, 0.0, 1.0], (len(mesh.vertices), 1))
    pts, nrm = even_surface_samples(mesh, normals, np.arange(len(mesh.faces)), 200)
    assert pts.shape == (200, 3) and np.allclose(nrm, [0, 0, 1])
    from scipy.spatial import cKDTree

    d, _ = cKDTree(pts).query(pts, k=2)
    spacing = np.sqrt(0.6 / 200)
    assert d[:, 1].min() > 0.4 * spacing  # no clumps
    assert d[:, 1].max() < 2.0 * spacing  # no holes
    assert pts[:, 0].min() > 0.005 and pts[:, 0].max() < 0.995


def _reference():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from film_reference import reference_film_um

    return reference_film_um


def test_film_has_no_reach_cut_off_on_a_curved_part():
    """Every sample whose cone reaches a point paints it: on a small doubly-curved sheet
    sprayed by tilted guns (cones reaching far across the part at grazing incidence) the
    prediction equals a brute-force sum over all (point, sample) pairs."""
    from stack.surface.demo_parts import sheet

    x, y = np.meshgrid(np.linspace(-0.3, 0.3, 31), np.linspace(-0.2, 0.2, 21), indexing="ij")
    mesh = sheet(x, y, 0.4 * (x**2 + y**2) + 0.3 * np.abs(x))
    normals = mesh.vertex_normals
    t = np.linspace(0.0, 1.0, 120)
    pos = np.c_[-0.45 + 0.9 * t, np.full_like(t, -0.05), 0.12 + 0.2 * np.abs(t - 0.5)]
    axes = np.c_[np.cos(3 * t), np.full_like(t, 0.3), -np.ones_like(t)]  # tilted, turning
    program = SprayProgram.from_speeds(pos, axes, np.full(len(t), 0.3), np.ones(len(t), bool))
    for model in (ParabolicModel.paper(), EllipticalBetaModel()):
        ours = predict_thickness(model, program, mesh.vertices, normals)
        ref = _reference()(model, program, mesh.vertices, normals)
        assert ref.max() > 10.0
        np.testing.assert_allclose(ours, ref, atol=1e-6)
    # the old 85 mm reach around the aim point missed the far, grazing paint
    guns, gun_axes = program.sub_samples()[:2]
    aim = guns + 0.1 * gun_axes
    far = np.linalg.norm(mesh.vertices[:, None] - aim[None], axis=2).min(axis=1) > 0.09
    assert ref[far].max() > 0.5
