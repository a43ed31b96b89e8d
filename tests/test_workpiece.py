"""Workpiece loading, units, pose, repair, errors and normals (stack/surface/workpiece.py)."""

from __future__ import annotations

import os
import warnings

import numpy as np
import pytest
import trimesh

from stack.errors import ConfigError, MeshError
from stack.surface import demo_parts
from stack.surface.workpiece import (
    UnitsGuessWarning,
    angle_weighted_vertex_normals,
    estimate_refined_faces,
    guess_units,
    load_workpiece,
    pose_matrix,
    refine_long_edges,
    workpiece_from_mesh,
)

DATA = os.path.join(os.path.dirname(__file__), "data")
BLOCK = os.path.join(DATA, "block_pocket_mm.stl")
PANEL = os.path.join(DATA, "panel_bent_m.ply")
MESSY = os.path.join(DATA, "panel_messy_m.obj")


def _angle_deg(a, b):
    cos = np.einsum("ij,ij->i", a, b) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


# ----------------------------------------------------------------------------- demo parts


@pytest.mark.parametrize(
    "name, extents, closed",
    [
        ("plate", (1.0, 0.6, 0.0), False),
        ("hood", (1.16, 1.4, 0.217), False),
        ("compound", (1.0, 0.6, 0.19), True),
    ],
)
def test_demo_parts_sizes_and_resolution(name, extents, closed):
    wp = load_workpiece(f"demo:{name}", spray_radius_m=0.06)  # fine enough: no error
    assert 10_000 <= len(wp.mesh.faces) <= 60_000
    np.testing.assert_allclose(wp.mesh.extents, extents, atol=2e-3)
    assert wp.closed is closed
    assert wp.source_units == "m" and wp.name == name
    tri = wp.mesh.triangles[wp.paintable_faces]
    assert np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max() < 0.03
    assert (wp.face_normals[wp.paintable_faces, 2] > 0).all()  # painted side faces +z
    assert all(v == 0 for v in wp.repairs.values())  # built clean


def test_compound_is_a_closed_solid_with_the_analytic_volume_and_top_area():
    wp = load_workpiece("demo:compound")
    mesh = wp.mesh
    assert mesh.is_watertight and mesh.is_winding_consistent
    # profile area x 0.6 m: flank 0.0108 + trough 0.026976 + plateau 0.039 + hump 0.039024
    # + ledge 0.027 (circular segment r = 0.11 / sin 40 deg, angle 80 deg)
    assert mesh.volume == pytest.approx(0.6 * 0.142800, rel=2e-3)
    r = 0.11 / np.sin(np.radians(40))
    top_length = 0.12 * np.sqrt(2) + 2 * r * np.radians(80) + 0.26 + 0.18
    assert wp.paintable_area_m2 == pytest.approx(0.6 * top_length, rel=1e-3)
    # bottom, end caps and the vertical walls are not painted
    assert not wp.paintable_faces[wp.face_normals[:, 2] < 0.17].any()


def test_unknown_demo_part():
    with pytest.raises(MeshError, match=r"^demo:wing: unknown demo part \(choose from demo:plate"):
        load_workpiece("demo:wing")


# ----------------------------------------------------------------------------- units


def _raw_vertices(path):
    return np.asarray(trimesh.load(path, process=False).vertices)


def test_mm_and_m_files_give_the_same_geometry(tmp_path):
    raw = trimesh.load(BLOCK, process=False)
    as_m = trimesh.Trimesh(raw.vertices * 1e-3, raw.faces, process=False)
    path_m = tmp_path / "block_m.ply"
    as_m.export(path_m)
    a = load_workpiece(BLOCK, units="mm")
    b = load_workpiece(str(path_m), units="m")
    np.testing.assert_allclose(a.mesh.bounds, [[0, 0, 0], [0.2, 0.12, 0.04]], atol=1e-9)
    # the STL holds float32 millimetres, so agreement is to float32 precision
    np.testing.assert_allclose(a.mesh.bounds, b.mesh.bounds, atol=1e-8)
    assert a.mesh.volume == pytest.approx(b.mesh.volume, rel=1e-6)
    assert a.paintable_area_m2 == pytest.approx(b.paintable_area_m2, rel=1e-6)
    assert len(a.mesh.vertices) == len(b.mesh.vertices)
    va = np.unique(np.round(a.mesh.vertices, 6), axis=0)
    vb = np.unique(np.round(b.mesh.vertices, 6), axis=0)
    np.testing.assert_allclose(va, vb, atol=1e-8)
    inch = load_workpiece(BLOCK, units="in")
    np.testing.assert_allclose(inch.mesh.extents, [200 * 0.0254, 120 * 0.0254, 40 * 0.0254])


def test_units_guess_is_announced_and_explicit_units_are_silent():
    with pytest.warns(UnitsGuessWarning, match=r"units mm \(guessed: the part is 200 mm across"):
        block = load_workpiece(BLOCK)
    assert block.source_units == "mm"
    assert any("units mm (guessed" in n for n in block.notes)
    np.testing.assert_allclose(block.mesh.extents, [0.2, 0.12, 0.04], atol=1e-9)
    with pytest.warns(UnitsGuessWarning, match=r"units m \(guessed: the part is 468 mm across"):
        panel = load_workpiece(PANEL)
    assert panel.source_units == "m"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert load_workpiece(BLOCK, units="mm").notes == ()


def test_units_guess_takes_the_spray_spot_and_the_workspace_into_account(tmp_path):
    """Issue 21: a 5 x 2.5 x 1.4 part without units is inches (127 mm); mm (5 mm) is not
    larger than the spray spot, m (5 m) beyond the workspace; the line names all three."""
    path = tmp_path / "block.stl"
    trimesh.creation.box([5.0, 2.5, 1.4]).export(path)
    with pytest.warns(UnitsGuessWarning):
        wp = load_workpiece(str(path), spray_radius_m=0.06)
    assert wp.source_units == "in"
    np.testing.assert_allclose(wp.mesh.extents, [0.127, 0.0635, 0.03556], atol=1e-9)
    assert wp.units_line == (
        "in (guessed: the part is 127 mm across; ruled out mm (5 mm: not larger than the 120 mm "
        "spray spot), m (5 m: larger than the 2.5 m workspace); --units / workpiece.units to "
        "override)"
    )
    # a robot's workspace (a callable, asked only when guessing) decides too
    assert guess_units("f", 1.5, 0.12, workspace_m=lambda: 2.0)[0] == "m"
    with pytest.raises(MeshError, match=r"no reading fits.*pass --units \(workpiece.units\)"):
        guess_units("f", 1.5, 0.12, workspace_m=lambda: 1.0)
    # 100 reads as 100 mm and as 2.54 m: with a 3 m workspace both fit, so it is refused
    with pytest.raises(MeshError) as exc:
        guess_units("part.stl", 100.0, 0.06, workspace_m=3.0)
    assert str(exc.value) == (
        "part.stl: the file has no units and its size does not tell them (mm and in both fit: "
        "largest extent 100 reads as mm: 100 mm, in: 2.54 m, m: 100 m); pass --units "
        "(workpiece.units)"
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert load_workpiece(str(path), units="in").units_line == "in (given)"


def test_gltf_is_turned_from_y_up_to_z_up(tmp_path):
    """glTF is Y-up by specification and trimesh keeps the file's axes: a box 0.3 tall along
    the file's +Y stands 0.3 tall along the cell's +Z, its file +Z (front) along -Y."""
    box = trimesh.creation.box((1.0, 0.3, 0.5)).apply_translation([0, 0.15, 0.25])
    path = tmp_path / "y_up.glb"
    box.export(path)
    wp = load_workpiece(str(path), spray_side=(0, 0, 1))
    np.testing.assert_allclose(wp.mesh.bounds, [[-0.5, -0.5, 0.0], [0.5, 0.0, 0.3]], atol=1e-9)
    assert wp.units_line == "m (from the file and Y-up: file +Y turned to the cell's +Z)"
    assert wp.paintable_area_m2 == pytest.approx(0.5, abs=1e-9)  # the 1.0 x 0.5 top


def test_glb_scene_is_concatenated_in_metres_without_a_guess(tmp_path):
    a = trimesh.creation.box((0.4, 0.3, 0.1))
    b = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    scene = trimesh.Scene()
    scene.add_geometry(a, node_name="box")
    scene.add_geometry(
        b, node_name="ball", transform=trimesh.transformations.translation_matrix([1, 0, 0])
    )
    path = tmp_path / "cell.glb"
    scene.export(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        wp = load_workpiece(str(path))
    assert wp.source_units == "m"
    assert len(wp.mesh.faces) == len(a.faces) + len(b.faces)
    assert wp.mesh.bounds[1, 0] == pytest.approx(1.1, abs=1e-6)  # node transform applied
    assert wp.mesh.bounds[1, 1] == pytest.approx(0.1, abs=1e-6)  # the file's z is -y
    assert wp.closed


def test_bad_units_option():
    with pytest.raises(ConfigError, match="unknown units 'ft'"):
        load_workpiece("demo:plate", units="ft")


# ----------------------------------------------------------------------------- pose


def test_pose_xyz_rpy_and_matrix_are_applied():
    pose = [1.0, 2.0, 3.0, 0.0, 0.0, np.pi / 2]
    wp = load_workpiece("demo:plate", pose=pose)
    np.testing.assert_allclose(wp.mesh.extents, [0.6, 1.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(wp.mesh.bounds.mean(axis=0), [1, 2, 3], atol=1e-9)
    np.testing.assert_allclose(wp.face_normals[:, 2], 1.0)
    same = load_workpiece("demo:plate", pose={"xyz": [1, 2, 3], "rpy_deg": [0, 0, 90]})
    np.testing.assert_allclose(same.mesh.vertices, wp.mesh.vertices, atol=1e-12)
    matrix = load_workpiece("demo:plate", pose=pose_matrix(pose))
    np.testing.assert_allclose(matrix.mesh.vertices, wp.mesh.vertices, atol=1e-12)


def test_pose_roll_turns_the_painted_side_and_spray_side_follows():
    # stand the plate up: roll +90 deg sends +z to -y; the robot is then on the -y side
    wp = load_workpiece("demo:plate", pose=[0, 0, 0.5, np.pi / 2, 0, 0], spray_side=(0, -1, 0))
    np.testing.assert_allclose(
        wp.face_normals, np.tile([0, -1, 0], (len(wp.face_normals), 1)), atol=1e-12
    )
    assert wp.paintable_faces.all()
    assert wp.mesh.bounds[:, 2] == pytest.approx([0.2, 0.8])


@pytest.mark.parametrize(
    "pose, message",
    [
        (np.diag([1.0, 1.0, -1.0, 1.0]), "reflection"),
        (np.diag([2.0, 1.0, 1.0, 1.0]), "not a rigid transform"),
        ([1, 2, 3], "4x4 matrix or x y z roll pitch yaw"),
        ({"xyz": [0, 0, 0], "rpy": [0, 0, 0], "rpy_deg": [0, 0, 0]}, "use keys xyz"),
    ],
)
def test_bad_pose(pose, message):
    with pytest.raises(ConfigError, match=message):
        load_workpiece("demo:plate", pose=pose)


# ----------------------------------------------------------------------------- repair


def test_repair_counts_on_a_messy_obj():
    wp = load_workpiece(MESSY, units="m")
    n_faces = 960  # the clean panel
    assert wp.repairs["degenerate_faces"] == 3
    assert wp.repairs["duplicate_faces"] == 5
    assert wp.repairs["winding_flips"] == len(range(3, n_faces, 7))
    assert wp.repairs["merged_vertices"] == 0
    assert len(wp.mesh.faces) == n_faces
    assert wp.mesh.is_winding_consistent
    clean = load_workpiece(PANEL, units="m")
    # OBJ text keeps ~8 significant digits, PLY is binary: same geometry to that precision
    assert wp.paintable_area_m2 == pytest.approx(clean.paintable_area_m2, rel=1e-7)
    np.testing.assert_allclose(
        np.sort(wp.face_normals[:, 2]), np.sort(clean.face_normals[:, 2]), atol=1e-6
    )


def test_stl_triangle_soup_vertices_are_merged():
    raw = trimesh.load(BLOCK, process=False)
    unique = len(np.unique(np.round(np.asarray(raw.vertices), 6), axis=0))
    wp = load_workpiece(BLOCK, units="mm")
    assert wp.repairs["merged_vertices"] == len(raw.faces) * 3 - unique
    assert len(wp.mesh.vertices) == unique
    assert wp.closed and wp.mesh.is_watertight


def test_inverted_sheet_and_solid_are_reoriented():
    plate = demo_parts.plate()
    flipped = trimesh.Trimesh(plate.vertices, plate.faces[:, ::-1], process=False)
    wp = workpiece_from_mesh(flipped)
    assert wp.repairs["orientation_flips"] == len(plate.faces)
    assert (wp.face_normals[:, 2] > 0.999).all()
    under = workpiece_from_mesh(flipped, spray_side=(0, 0, -1))  # gun below the sheet
    assert (under.face_normals[:, 2] < -0.999).all()

    box = trimesh.creation.box((0.5, 0.4, 0.3))
    inside_out = trimesh.Trimesh(box.vertices, box.faces[:, ::-1], process=False)
    solid = workpiece_from_mesh(inside_out)
    assert solid.closed and solid.repairs["orientation_flips"] == 12
    assert solid.mesh.volume == pytest.approx(0.06)
    # paint only what the robot above sees: the 2 top triangles
    assert solid.paintable_faces.sum() == 2
    assert (solid.face_normals[solid.paintable_faces] @ [0, 0, 1] > 0.999).all()


# ----------------------------------------------------------------------------- errors


def _one_line(exc_info):
    msg = str(exc_info.value)
    assert "\n" not in msg
    return msg


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(MeshError) as e:
        load_workpiece(str(tmp_path / "nope.stl"))
    assert _one_line(e) == f"{tmp_path / 'nope.stl'}: file not found"
    with pytest.raises(MeshError, match="is a directory"):
        load_workpiece(str(tmp_path))


def test_corrupt_and_not_a_mesh_files(tmp_path):
    with pytest.raises(MeshError) as e:
        load_workpiece(os.path.join(DATA, "corrupt.stl"))
    assert _one_line(e).endswith("corrupt.stl: not a readable mesh (unrecognised binary content)")
    text = tmp_path / "notes.ply"
    text.write_text("this is a shopping list\n")
    with pytest.raises(MeshError, match=r"notes.ply: not a readable mesh \(Not a ply file!\)"):
        load_workpiece(str(text))
    cloud = tmp_path / "scan.ply"
    trimesh.PointCloud(np.random.default_rng(0).random((20, 3))).export(cloud)
    with pytest.raises(MeshError, match=r"scan.ply: not a surface mesh \(contains PointCloud\)"):
        load_workpiece(str(cloud))


def test_empty_meshes(tmp_path):
    empty = tmp_path / "empty.stl"
    empty.write_bytes(b"")
    with pytest.raises(MeshError, match=r"empty.stl: empty mesh \(no triangles\)"):
        load_workpiece(str(empty), units="mm")
    flat = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], process=False)
    with pytest.raises(MeshError, match=r"<memory>: empty mesh \(all 1 triangles are degenerate\)"):
        workpiece_from_mesh(flat)


def test_nan_coordinates():
    with pytest.raises(MeshError) as e:
        load_workpiece(os.path.join(DATA, "nan_vertices.obj"), units="m")
    assert _one_line(e).endswith("nan_vertices.obj: mesh has 2 vertices with NaN/inf coordinates")


def test_nothing_faces_the_gun():
    with pytest.raises(MeshError, match=r"no face is within 80 deg of the spray side"):
        load_workpiece("demo:plate", spray_side=(1, 0, 0))


def test_too_coarse_is_refined_automatically_or_refused_on_opt_out():
    with pytest.raises(MeshError) as e:
        load_workpiece(BLOCK, units="mm", spray_radius_m=0.06, subdivide=False)
    msg = _one_line(e)
    assert msg.endswith(
        "block_pocket_mm.stl: mesh too coarse for the 60 mm spray radius (longest edge 87.4 mm"
        " > 30.0 mm); refinement is switched off (subdivide=False)"
    )
    coarse = load_workpiece(BLOCK, units="mm")
    auto = load_workpiece(BLOCK, units="mm", spray_radius_m=0.06)
    assert any(n.startswith("refined automatically: longest edge 87.4 mm") for n in auto.notes)
    fine = load_workpiece(BLOCK, units="mm", spray_radius_m=0.06, subdivide=True)
    assert len(fine.mesh.faces) == len(auto.mesh.faces)
    tri = fine.mesh.triangles[fine.paintable_faces]
    assert np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max() <= 0.03
    assert fine.repairs["subdivided_faces"] == len(fine.mesh.faces) - len(coarse.mesh.faces) > 0
    assert fine.mesh.is_watertight and fine.mesh.is_winding_consistent
    assert fine.mesh.volume == pytest.approx(coarse.mesh.volume, rel=1e-12)
    assert fine.paintable_area_m2 == pytest.approx(coarse.paintable_area_m2, rel=1e-12)


def test_refine_long_edges_is_conforming():
    box = trimesh.creation.box((1.0, 0.5, 0.2))
    fine, parent = refine_long_edges(box, 0.1)
    assert fine.is_watertight and fine.is_winding_consistent
    assert fine.edges_unique_length.max() <= 0.1
    assert fine.volume == pytest.approx(0.1)
    np.testing.assert_allclose(
        np.bincount(parent, fine.area_faces, minlength=12), box.area_faces, rtol=1e-12
    )


def test_subdivision_face_count_is_estimated_exactly():
    box = trimesh.creation.box((1.0, 0.5, 0.2))
    for h in (0.1, 0.07, 0.03):
        fine, _ = refine_long_edges(box, h)
        assert estimate_refined_faces(box, h) == (len(fine.faces), True)
    # masked: exact for the masked faces, their unmasked neighbours are counted once
    coarse = load_workpiece(BLOCK, units="mm")
    fine = load_workpiece(BLOCK, units="mm", spray_radius_m=0.06, subdivide=True)
    estimate, complete = estimate_refined_faces(coarse.mesh, 0.03, coarse.paintable_faces)
    assert complete and 0.97 * len(fine.mesh.faces) <= estimate <= len(fine.mesh.faces)


def test_subdividing_a_part_in_the_wrong_units_is_refused_at_once():
    # a 50 m sheet (a drawing in mm read as m): --subdivide used to die in numpy's
    # _ArrayMemoryError; now refused before allocating, naming the estimate, limit and units
    sheet = trimesh.Trimesh(
        [[0, 0, 0], [50, 0, 0], [50, 30, 0], [0, 30, 0]], [[0, 1, 2], [0, 2, 3]]
    )
    with pytest.raises(MeshError) as e:
        workpiece_from_mesh(sheet, spray_radius_m=0.06, subdivide=True, source="sheet.stl")
    assert _one_line(e) == (
        "sheet.stl: subdividing to edges <= 30.0 mm would make about 1.05e+07 faces (limit "
        "5,000,000); the part measures 50 x 30 x 0 m with the file read in m: check the units "
        "(workpiece.units / --units) and the spray radius"
    )
    with pytest.raises(MeshError, match=r"would make about 4.09e\+08 faces \(limit 5,000,000\)"):
        load_workpiece(BLOCK, units="m", spray_radius_m=0.06, subdivide=True)
    fine = workpiece_from_mesh(sheet, units="mm", spray_radius_m=0.06, subdivide=True)
    assert fine.mesh.extents[0] == pytest.approx(0.05)  # the same file in mm is fine
    with pytest.raises(
        MeshError, match=r"^<memory>: .* would make about 1.02e\+04 faces \(limit 1,000\)"
    ):
        workpiece_from_mesh(sheet, units="mm", spray_radius_m=0.002, subdivide=True, max_faces=1000)


def test_refine_long_edges_stops_at_the_face_limit():
    box = trimesh.creation.box((1.0, 0.5, 0.2))
    with pytest.raises(MeshError) as e:
        refine_long_edges(box, 0.03, max_faces=5000)
    assert _one_line(e).startswith(
        "subdividing to edges <= 30.0 mm needs more than 5,000 faces (the limit): "
    )
    assert len(refine_long_edges(box, 0.03, max_faces=None)[0].faces) == 21504


# ----------------------------------------------------------------------------- normals


def test_vertex_normals_match_a_sphere_analytically():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.3)
    wp = workpiece_from_mesh(sphere, spray_side=(0, 0, 1), max_spray_angle_deg=90)
    radial = wp.mesh.vertices / np.linalg.norm(wp.mesh.vertices, axis=1, keepdims=True)
    all_faces = angle_weighted_vertex_normals(wp.mesh)
    error = _angle_deg(all_faces, radial)  # outward; 2562 vertices, ~3.7 deg edge angle
    assert error.max() < 0.2 and error.mean() < 0.06
    assert (
        wp.closed and (np.einsum("ij,ij->i", wp.face_normals, wp.mesh.triangles_center) > 0).all()
    )


def test_vertex_normals_match_an_open_cylinder_and_face_the_gun():
    # half cylinder r = 0.25 m (axis y), 48 segments over 180 deg; this grid winds inward
    t = np.linspace(0, np.pi, 49)
    y = np.linspace(0, 0.5, 26)
    tt, yy = np.meshgrid(t, y, indexing="ij")
    sheet = demo_parts.sheet(0.25 * np.cos(tt), yy, 0.25 * np.sin(tt))
    assert (sheet.face_normals[:, 2] < 0).all()
    wp = workpiece_from_mesh(sheet, max_spray_angle_deg=90)
    assert wp.repairs["orientation_flips"] == len(sheet.faces)  # turned to the gun (+z)
    v = wp.mesh.vertices
    radial = np.column_stack([v[:, 0], np.zeros(len(v)), v[:, 2]]) / 0.25
    error = _angle_deg(wp.vertex_normals, radial)
    edge = np.abs(v[:, 2]) < 1e-9  # the two straight sheet edges see faces on one side only
    assert error[~edge].max() < 1e-5  # arccos round-off
    np.testing.assert_allclose(error[edge], 180 / 48 / 2)


def test_angle_weights_ignore_how_faces_are_split():
    # a cube corner: one face has 1 triangle at the corner, another 2; angles still give
    # exactly the diagonal, counting triangles would not
    cube = trimesh.creation.box((1, 1, 1))
    normals = angle_weighted_vertex_normals(cube)
    expected = np.sign(cube.vertices) / np.sqrt(3)
    np.testing.assert_allclose(normals, expected, atol=1e-12)


def test_vertex_normals_use_painted_faces_at_the_painted_edge():
    wp = load_workpiece("demo:compound")
    v = wp.mesh.vertices
    # plateau vertices on the y = -0.3 end cap border, away from the creases
    rim = (np.abs(v[:, 1] + 0.3) < 1e-9) & (np.abs(v[:, 2] - 0.15) < 1e-9)
    rim &= (v[:, 0] > -0.14) & (v[:, 0] < 0.08)
    assert rim.sum() > 10
    np.testing.assert_allclose(
        wp.vertex_normals[rim], np.tile([0, 0, 1.0], (rim.sum(), 1)), atol=1e-12
    )
    blended = angle_weighted_vertex_normals(wp.mesh)[rim]
    assert (blended[:, 1] < -0.5).all()  # what an all-faces normal would give


def test_spray_side_options_select_the_painted_faces():
    wp = load_workpiece("demo:compound", spray_side=[(0, 0, 1), (1, 0, 0)])
    right_wall = np.abs(wp.mesh.triangles_center[:, 0] - 0.5) < 1e-9
    assert wp.paintable_faces[right_wall].all()
    steep = load_workpiece("demo:compound", max_spray_angle_deg=30)
    n_z = steep.face_normals[:, 2]
    assert not steep.paintable_faces[n_z < np.cos(np.radians(30))].any()
    assert steep.paintable_faces[n_z > 0.99].all()
    with pytest.raises(ConfigError, match="zero or non-finite direction"):
        load_workpiece("demo:plate", spray_side=(0, 0, 0))


def test_occlusion_drops_shadowed_faces():
    # a 0.2 m box hovering over the plate hides the 20 x 20 x 2 plate triangles below it
    box = trimesh.creation.box((0.2, 0.2, 0.1))
    box.apply_translation([0, 0, 0.3])
    both = trimesh.util.concatenate([demo_parts.plate(), box])
    plain = workpiece_from_mesh(both)
    shadowed = workpiece_from_mesh(both, occlusion=True)
    assert plain.paintable_faces.sum() == 12_000 + 2
    assert shadowed.paintable_faces.sum() == 12_000 - 800 + 2
    c = shadowed.mesh.triangles_center
    under = (np.abs(c[:, 0]) < 0.1) & (np.abs(c[:, 1]) < 0.1) & (c[:, 2] == 0)
    assert not shadowed.paintable_faces[under].any()
    # nothing on the compound is shadowed from above
    compound = load_workpiece("demo:compound", occlusion=True)
    assert compound.paintable_faces.sum() == load_workpiece("demo:compound").paintable_faces.sum()


def test_needle_triangle_takes_its_neighbours_normal():
    # a fan corner nearly on the edge 0-1: the needle (0, 1, 4) is 1e-7 m high and 1e-5 m
    # off the plane, so its own normal points sideways (90 deg off +z)
    vertices = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 1e-7, 1e-5]]
    faces = [[0, 1, 4], [0, 4, 2], [4, 1, 2], [0, 2, 3]]
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    assert abs(mesh.face_normals[0] @ [0, 0, 1]) < 0.1
    wp = workpiece_from_mesh(mesh)
    assert wp.repairs["needle_normals"] == 1
    assert np.all(wp.face_normals @ [0, 0, 1] > 0.999) and wp.paintable_faces.all()
    assert np.all(wp.vertex_normals @ [0, 0, 1] > 0.999)
    assert any("needle triangles" in n for n in wp.notes)


# ----------------------------------------------------------------------------- spray sides


def _labels(wp):
    return sorted(side.label for side in wp.sides())


def test_spray_sides_are_chosen_from_the_part():
    """Issue 21: a sheet standing on edge gets its two faces (not the +z rim); a solid its
    large faces but the bottom it rests on; the fixture side, when named, is left out."""
    on_edge = trimesh.creation.box((0.356, 0.003, 0.356)).apply_translation([0, 0, 0.178])
    wp = workpiece_from_mesh(on_edge, spray_side="auto")
    assert _labels(wp) == ["+y", "-y"]
    assert [s.area_m2 for s in wp.sides()] == pytest.approx([0.356**2] * 2, rel=1e-6)
    assert wp.sides_line() == (
        "-y 0.1267 m^2, +y 0.1267 m^2 (chosen: a sheet's two faces; fixture: auto, none for a "
        "sheet)"
    )
    held = workpiece_from_mesh(on_edge, spray_side="auto", fixture_side=(0, 1, 0))
    assert _labels(held) == ["-y"]
    assert "the sheet's face the fixture leaves visible; fixture on +y" in held.sides_line()
    block = trimesh.creation.box((0.5, 0.3, 0.2))
    assert _labels(workpiece_from_mesh(block, spray_side="auto")) == ["+y", "+z", "-y"]
    assert _labels(workpiece_from_mesh(block, spray_side="auto", fixture_side="none")) == [
        "+y",
        "+z",
        "-y",
        "-z",
    ]
    # flanks smaller than the spray spot get the top view's overspray, not passes of their own
    small = trimesh.creation.box((0.127, 0.0635, 0.0356))
    assert _labels(workpiece_from_mesh(small, spray_side="auto", spray_radius_m=0.06)) == ["+z"]
    # an open sheet written face down, lying flat, is painted from above
    down = demo_parts.plate()
    down.faces = down.faces[:, ::-1]
    assert _labels(workpiece_from_mesh(down, spray_side="auto")) == ["+z"]


def test_a_side_that_sees_little_of_the_part_is_noted():
    on_edge = trimesh.creation.box((0.356, 0.003, 0.356)).apply_translation([0, 0, 0.178])
    wp = workpiece_from_mesh(on_edge, spray_side=(0, 0, 1))
    (note,) = [n for n in wp.notes if n.startswith("spray side")]
    assert note == (
        "spray side +z sees only 0.001068 m^2 (0.4 % of the part's 0.2577 m^2); +y would see "
        "most (0.1267 m^2, 49.2 %)"
    )
    plate = workpiece_from_mesh(demo_parts.plate(), spray_side=(0, 0, 1))
    assert not any(n.startswith("spray side") for n in plate.notes)
