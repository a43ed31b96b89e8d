"""Patches: region growing, sharp-edge breaks, sliver merge, overrides, seams."""

from __future__ import annotations

import os

import numpy as np
import pytest
import trimesh

from stack.errors import ConfigError
from stack.scenario import PathsScenario, parse_scenario
from stack.surface.segmentation import SegmentationOptions, segment
from stack.surface.workpiece import load_workpiece, workpiece_from_mesh

DATA = os.path.join(os.path.dirname(__file__), "data")
R_TROUGH = 0.11 / np.sin(np.radians(40))
ARC = R_TROUGH * np.radians(80)  # trough / hump arc length


@pytest.fixture(scope="module")
def compound():
    return load_workpiece("demo:compound")


@pytest.fixture(scope="module")
def plate():
    return load_workpiece("demo:plate")


def test_compound_comes_out_as_its_five_surfaces(compound):
    patches = segment(compound)
    assert len(patches) == 5
    by_name = {}
    for p in patches:
        if p.normal[0] < -0.5:
            by_name["flank"] = p
        elif p.max_deviation_deg < 1:
            by_name["plateau" if p.centroid[0] < 0.2 else "ledge"] = p
        else:
            by_name["trough" if p.centroid[2] < 0.15 else "hump"] = p
    assert sorted(by_name) == ["flank", "hump", "ledge", "plateau", "trough"]
    area = {k: p.area_m2 for k, p in by_name.items()}
    assert area["flank"] == pytest.approx(0.6 * 0.12 * np.sqrt(2), rel=1e-9)
    assert area["plateau"] == pytest.approx(0.6 * 0.26, rel=1e-9)
    assert area["ledge"] == pytest.approx(0.6 * 0.18, rel=1e-9)
    assert area["trough"] == pytest.approx(0.6 * ARC, rel=1e-3)
    assert area["hump"] == pytest.approx(0.6 * ARC, rel=1e-3)
    np.testing.assert_allclose(by_name["flank"].normal, [-np.sqrt(0.5), 0, np.sqrt(0.5)], atol=1e-9)
    for k in ("trough", "hump"):
        np.testing.assert_allclose(by_name[k].normal, [0, 0, 1], atol=1e-6)
        assert 37 < by_name[k].max_deviation_deg < 40
    # numbered by decreasing area; every paintable face has a patch, nothing else has
    assert [p.area_m2 for p in patches] == sorted((p.area_m2 for p in patches), reverse=True)
    np.testing.assert_array_equal(patches.face_patch >= 0, compound.paintable_faces)

    idx = {k: p.index for k, p in by_name.items()}
    pairs = {s.patches for s in patches.seams}
    expected = [("flank", "trough"), ("trough", "plateau"), ("plateau", "hump"), ("hump", "ledge")]
    assert pairs == {tuple(sorted((idx[a], idx[b]))) for a, b in expected}
    for a, b in expected:
        seam = patches.seam(idx[b], idx[a])
        assert seam.length_m == pytest.approx(0.6, abs=1e-9)
        assert len(seam.polylines) == 1 and len(seam.polylines[0]) == 61
        assert (seam.dihedral_deg > 37) and seam.angle_deg == pytest.approx(
            45.0 if "flank" in (a, b) else 0.0, abs=1e-4
        )
    assert patches[idx["plateau"]].neighbours == tuple(sorted((idx["trough"], idx["hump"])))


def test_seam_polylines_are_ordered_chains(compound):
    patches = segment(compound)
    mesh = compound.mesh
    edge_set = {tuple(e) for e in np.sort(mesh.edges_unique, axis=1).tolist()}
    for seam in patches.seams:
        line = seam.polylines[0]
        steps = np.sort(np.column_stack([line[:-1], line[1:]]), axis=1)
        assert all(tuple(s) in edge_set for s in steps.tolist())
        y = mesh.vertices[line, 1]
        assert sorted([y[0], y[-1]]) == pytest.approx([-0.3, 0.3])
        assert np.all(np.diff(y) > 0) or np.all(np.diff(y) < 0)


def test_plate_and_hood_are_one_patch():
    plate = segment(load_workpiece("demo:plate"))
    assert len(plate) == 1 and plate[0].area_m2 == pytest.approx(0.6)
    assert plate.seams == ()
    hood_wp = load_workpiece("demo:hood", spray_radius_m=0.06)
    hood = segment(hood_wp)
    assert len(hood) == 1
    assert hood[0].area_m2 == pytest.approx(hood_wp.paintable_area_m2)
    assert 20 < hood[0].max_deviation_deg < 45  # crowned, but within one patch


def test_region_growing_splits_a_smooth_bend():
    # sheet-metal panel: flat, 30 mm bend up 75 deg, flange: no sharp edge, too much turn
    wp = load_workpiece(os.path.join(DATA, "panel_bent_m.ply"), units="m")
    patches = segment(wp)
    assert len(patches) == 2
    np.testing.assert_allclose(patches[0].normal, [0, 0, 1], atol=0.02)
    flange = np.degrees(np.arccos(patches[1].normal[2]))
    assert 65 < flange < 75 and patches[1].normal[0] < 0
    assert patches.seams[0].length_m == pytest.approx(0.3)
    messy = segment(load_workpiece(os.path.join(DATA, "panel_messy_m.obj"), units="m"))
    np.testing.assert_array_equal(messy.face_patch, patches.face_patch)  # order-independent


def test_max_deviation_is_respected_on_a_sphere():
    sphere = workpiece_from_mesh(trimesh.creation.icosphere(subdivisions=4, radius=0.5))
    patches = segment(sphere, SegmentationOptions(min_patch_area_m2=0))
    assert len(patches) > 3
    assert max(p.max_deviation_deg for p in patches) < 46  # 45 + running-mean drift
    tight = segment(sphere, SegmentationOptions(max_normal_deviation_deg=20, min_patch_area_m2=0))
    assert len(tight) > len(patches)
    assert max(p.max_deviation_deg for p in tight) < 21


def test_sharp_edge_threshold(compound):
    # with creases allowed up to 50 deg the 40 deg rims no longer break: flank | rest
    patches = segment(compound, SegmentationOptions(sharp_edge_deg=50))
    assert len(patches) == 2
    assert patches[1].area_m2 == pytest.approx(0.6 * 0.12 * np.sqrt(2))


def test_slivers_merge_into_the_most_similar_neighbour(compound):
    # flank (0.102 m^2) and ledge (0.108 m^2) are slivers at 0.12 m^2: each has one neighbour
    patches = segment(compound, SegmentationOptions(min_patch_area_m2=0.12))
    areas = sorted(p.area_m2 for p in patches)
    assert areas == pytest.approx(
        [0.6 * 0.26, 0.6 * (ARC + 0.12 * np.sqrt(2)), 0.6 * (ARC + 0.18)], rel=1e-3
    )


def test_fillets_are_merged_into_the_faces_they_round(tmp_path):
    block = load_workpiece(os.path.join(DATA, "block_pocket_mm.stl"), units="mm")
    raw = segment(block, SegmentationOptions(min_patch_area_m2=0))
    merged = segment(block)
    assert len(raw) > 10  # fillet strips and corner blends on their own
    assert len(merged) == 2  # top with its fillets, pocket floor with its fillets
    assert merged[0].area_m2 == pytest.approx(block.paintable_area_m2 - merged[1].area_m2)
    assert merged[1].centroid[2] == pytest.approx(0.025, abs=1e-3)  # pocket floor 15 mm down
    assert merged.seams == ()  # separated by unpainted pocket walls


def test_isolated_slivers_are_left_unpainted_and_noted(plate):
    speck = trimesh.Trimesh(
        [[2, 0, 0], [2.005, 0, 0], [2.005, 0.005, 0], [2, 0.005, 0]], [[0, 1, 2], [0, 2, 3]]
    )
    wp = workpiece_from_mesh(trimesh.util.concatenate([plate.mesh, speck]))
    patches = segment(wp)
    assert len(patches) == 1
    assert (patches.face_patch == -1).sum() == 2
    assert patches.notes == ("1 isolated sliver(s) below 0.005 m^2 left unpainted (2.5e-05 m^2)",)


def test_target_count_merges_the_most_similar_neighbours(compound):
    total = compound.paintable_area_m2
    three = segment(compound, target_count=3)
    assert len(three) == 3
    # plateau + hump + ledge join first (flattest union), flank and trough stay apart
    assert [p.area_m2 for p in three] == pytest.approx(
        [0.6 * (0.26 + ARC + 0.18), 0.6 * ARC, 0.6 * 0.12 * np.sqrt(2)], rel=1e-3
    )
    assert sum(p.area_m2 for p in three) == pytest.approx(total)
    one = segment(compound, target_count=1)
    assert len(one) == 1 and one.seams == ()
    eight = segment(compound, target_count=8)
    assert len(eight) == 8
    assert any("re-grown" in n for n in eight.notes)
    assert sum(p.area_m2 for p in eight) == pytest.approx(total)


def test_target_count_that_cannot_be_reached(plate):
    with pytest.raises(ConfigError, match=r"cannot split the surface into 3 patches: only 1 found"):
        segment(plate, target_count=3)
    with pytest.raises(ConfigError, match="target_count must be a positive integer"):
        segment(plate, target_count=0)


def test_label_override(plate):
    x = plate.mesh.triangles_center[:, 0]
    labels = np.where(x < 0, 7, 42)
    labels[np.abs(plate.mesh.triangles_center[:, 1]) > 0.25] = -1  # 50 mm margins unpainted
    patches = segment(plate, labels=labels)
    assert len(patches) == 2
    assert [p.area_m2 for p in patches] == pytest.approx([0.25, 0.25])
    assert (patches.face_patch == -1).sum() == (labels == -1).sum()
    assert set(np.unique(patches.face_patch)) == {-1, 0, 1}
    assert len(patches.seams) == 1 and patches.seams[0].length_m == pytest.approx(0.5)
    assert patches.notes == ("patches from user labels",)


@pytest.mark.parametrize(
    "labels, message",
    [
        (np.zeros(5, int), "labels: got 5 entries, the mesh has 12000 faces"),
        (np.full(12000, -2), "labels must be >= -1"),
        (np.full(12000, 0.5), "labels must be integers"),
        (np.full(12000, -1), "no face is assigned"),
    ],
)
def test_bad_labels(plate, labels, message):
    with pytest.raises(ConfigError, match=message):
        segment(plate, labels=labels)


@pytest.mark.parametrize(
    "key, value",
    [("max_normal_deviation_deg", 0), ("sharp_edge_deg", -1), ("min_patch_area_m2", -0.1)],
)
def test_bad_options(key, value):
    with pytest.raises(ConfigError, match=f"segmentation.{key}: Input should be greater"):
        parse_scenario({"segmentation": {key: value}}, model=PathsScenario)


def test_submesh_carries_patch_local_normals(compound):
    patches = segment(compound)
    flank = next(p for p in patches if p.normal[0] < -0.5)
    sub = patches.submesh(flank.index)
    assert len(sub.faces) == len(flank.faces)
    np.testing.assert_allclose(sub.vertices, compound.mesh.vertices[sub.metadata["vertex_index"]])
    # the seam with the trough: local normals stay the flank's, global ones blend
    np.testing.assert_allclose(
        sub.vertex_normals, np.tile(flank.normal, (len(sub.vertices), 1)), atol=1e-9
    )
    blended = patches.submesh(flank.index, local_normals=False).vertex_normals
    assert (blended[:, 0] > -0.6).any()
    assert patches.summary()["patches"] == 5


def test_strip_narrower_than_the_spray_joins_a_neighbour():
    from stack.surface.corpus import sharp_panel

    wp = workpiece_from_mesh(sharp_panel(), spray_radius_m=0.06)
    alone = segment(wp, SegmentationOptions(min_patch_width_mm=None))
    merged = segment(wp, SegmentationOptions(min_patch_width_mm=120))
    assert len(alone) == 4 and len(merged) == 3
    bevel = min(alone, key=lambda p: p.area_m2)  # the 49 mm strip between two sharp creases
    assert bevel.area_m2 == pytest.approx(0.049 * 1.7, rel=0.05)
    top = merged[0]  # it joins the top, with which it shares as long a seam, the larger one
    assert top.area_m2 == pytest.approx(alone[0].area_m2 + bevel.area_m2, rel=1e-9)
    assert top.max_deviation_deg <= 45.0
    assert any("narrower than 120 mm" in n for n in merged.notes)
