"""A corpus of real-world part kinds, made in code and written as the files a user would bring.

Each part is at least as hard as a failure seen with public CAD meshes (issue 14):

``sharp_panel``  sheet-metal panel 1.7 m x 1.0 m with a ridge, a 49 mm bevel strip between two
                 sharp creases and bent flanges, exported coarse: long strip triangles, every
                 edge >= 70 mm (OBJ, mm).
``perforated``   tray bottom 356 x 356 x 3.2 mm with 24 round holes of 8-60 mm diameter, fan /
                 sliver / needle triangulation, written tilted 20 deg in an assembly frame
                 (STL, mm).
``bracket``      machined block 130 x 60 x 35 mm with a 60 x 36 x 15 mm pocket and a 15 mm step
                 (STL, mm): every face smaller than the 120 mm spray spot.
``tray``         thin-walled tray 500 x 350 x 40 mm (2 mm walls), painted inside and outside:
                 ``spray_side`` +z and -z (STL, mm).
``assembly``     multi-body GLB scene (metres): base plate, housing, horizontal tank, lid,
                 bodies touching and shadowing each other.
``crease``       two doubly-curved faces meeting at a 50 deg character line (PLY, m).

The kinds of public meshes of issue 21, which must plan with no flags (no units, no spray
side):

``on_edge``      the perforated sheet, 356 x 356 x 3 mm, standing on edge: its faces look
                 along +-y (STL, mm, no units in the file).
``truck``        a truck-like body, 1.9 x 0.86 x 0.92 m: box cab, box bed, four wheels, in
                 glTF's Y-up frame (GLB, metres).
``inch_block``   machined block 5 x 2.5 x 1.4 in with a 0.2 in deep pocket, written in inches
                 (STL, no units in the file).

with ``crease`` (a curved CAD part) and ``perforated`` (a plate with holes).

:func:`write_corpus` writes them into a folder and returns :class:`CorpusPart` entries with
the config each needs (only the spray sides, as a user would state them).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import trimesh

from stack.surface.demo_parts import grid_faces
from stack.surface.workpiece import GLTF_TO_Z_UP


@dataclass(frozen=True)
class CorpusPart:
    """One corpus file: where it is, its units, the config it needs and its 200-point bar."""

    name: str
    path: str
    units: str
    config: dict = field(default_factory=dict)
    min_in_tolerance: float = 0.95


def sharp_panel() -> trimesh.Trimesh:
    """Open sheet, metres. Across y: flange 70 deg down | bevel strip 35 deg, 49 mm wide |
    top (a +-8 deg ridge at y = 0) | flange 35 deg down; every crease but the ridge is
    sharper than 30 deg, so the bevel is a sliver patch between two large ones. Along x only
    7 vertex columns (283 mm): faces are long strips, as a coarse CAD export leaves them."""
    t8, t35, t70 = (np.tan(np.radians(a)) for a in (8.0, 35.0, 70.0))
    ys = [-0.50, -0.44, -0.40, -0.20, 0.0, 0.20, 0.35, 0.50]
    slopes = [t70, t35, 0.0, t8, -t8, 0.0, -t35]
    zs = [0.0]
    for k, slope in enumerate(slopes):
        zs.append(zs[-1] + slope * (ys[k + 1] - ys[k]))
    xs = np.linspace(-0.85, 0.85, 7)
    x, y = np.meshgrid(xs, ys, indexing="ij")
    z = np.broadcast_to(np.asarray(zs), x.shape)
    vertices = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    return trimesh.Trimesh(vertices, grid_faces(len(xs), len(ys)), process=False)


def perforated() -> trimesh.Trimesh:
    """356 x 356 x 3.2 mm plate with 24 round holes of 8-60 mm diameter (mm), triangulated as
    CAD exporters do: the face between a hole and its cell is zipped by angle (long fans from
    few cell points to many hole points), cell sides carry points 2 µm from each corner
    (needle triangles), and the plate is written tilted 20 deg in an assembly frame, so the
    needles' float32 STL coordinates give them unreliable normals."""
    mesh = perforated_plate(3.2)
    tilt = trimesh.transformations.rotation_matrix(np.radians(20.0), [1.0, 0.5, 0.0])
    tilt[:3, 3] = [1500.0, 800.0, 400.0]
    return mesh.apply_transform(tilt)


def on_edge() -> trimesh.Trimesh:
    """The perforated sheet, 3 mm thick, standing on its lower edge at z = 0 with its faces
    looking along +-y (mm): the default +z would see only its rim."""
    mesh = perforated_plate(3.0)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1.0, 0.0, 0.0]))
    return mesh.apply_translation([0.0, 0.0, -mesh.bounds[0, 2]])


def perforated_plate(thick: float) -> trimesh.Trimesh:
    """The 356 x 356 mm plate with 24 holes, ``thick`` mm, lying in z = 0 .. thick (mm)."""
    rng = np.random.default_rng(14)
    n_cells, size = 5, 356.0
    edges = np.linspace(-size / 2, size / 2, n_cells + 1)
    pitch = size / n_cells
    points: dict[tuple[float, float], int] = {}

    def vid(xy) -> int:
        key = (round(float(xy[0]), 9), round(float(xy[1]), 9))
        return points.setdefault(key, len(points))

    def side(a, b) -> list[np.ndarray]:
        a, b = np.asarray(a, float), np.asarray(b, float)
        u = (b - a) / np.linalg.norm(b - a)
        return [a, a + 0.002 * u, (a + b) / 2, b - 0.002 * u]  # b belongs to the next side

    top, circles = [], []
    for i in range(n_cells):
        for j in range(n_cells):
            c = [(edges[i], edges[j]), (edges[i + 1], edges[j])]
            c += [(edges[i + 1], edges[j + 1]), (edges[i], edges[j + 1])]
            loop = [p for k in range(4) for p in side(c[k], c[(k + 1) % 4])]
            centre = np.array([(edges[i] + edges[i + 1]) / 2, (edges[j] + edges[j + 1]) / 2])
            k = i * n_cells + j
            if k >= 24:
                hub = vid(centre)
                ids = [vid(p) for p in loop]
                top += [(hub, ids[m], ids[(m + 1) % len(ids)]) for m in range(len(ids))]
                continue
            radius = 4.0 + 26.0 * ((k * 7) % 11) / 10.0
            centre = centre + rng.uniform(-1, 1, 2) * max(0.0, pitch / 2 - radius - 3.0)
            n = int(rng.choice([16, 24, 40, 64, 128]))
            phase = rng.uniform(0, 2 * np.pi)
            ang = phase + np.arange(n) * 2 * np.pi / n
            ring = [vid(centre + radius * np.array([np.cos(t), np.sin(t)])) for t in ang]
            circles.append(ring)
            top += _zip_loops(loop, [vid(p) for p in loop], centre, ang, ring)
    xy = np.zeros((len(points), 2))
    for key, index in points.items():
        xy[index] = key
    n_v = len(xy)
    vertices = np.vstack(
        [np.column_stack([xy, np.full(n_v, thick)]), np.column_stack([xy, np.zeros(n_v)])]
    )
    faces = [np.asarray(top), np.asarray(top)[:, ::-1] + n_v]
    rim = [vid(p) for a, b in _rim_segments(edges) for p in side(a, b)]
    for loop in [rim, *[ring[::-1] for ring in circles]]:
        a = np.asarray(loop)
        b = np.roll(a, -1)
        faces += [np.column_stack([a, b + n_v, b]), np.column_stack([a, a + n_v, b + n_v])]
    mesh = trimesh.Trimesh(vertices, np.vstack(faces), process=False)
    mesh.merge_vertices()
    trimesh.repair.fix_normals(mesh)
    return mesh


def _rim_segments(edges):
    """The plate outline as cell sides, counter-clockwise from the (-, -) corner."""
    lo, hi = edges[0], edges[-1]
    rising, falling = list(edges), list(edges[::-1])
    pts = [(x, lo) for x in rising] + [(hi, y) for y in rising[1:]]
    pts += [(x, hi) for x in falling[1:]] + [(lo, y) for y in falling[1:]]
    return list(zip(pts[:-1], pts[1:], strict=True))


def _zip_loops(loop_xy, loop_ids, centre, ring_angles, ring_ids):
    """Triangles between an outer loop and an inner circle, merged by angle about the centre
    (counter-clockwise seen from +z)."""
    rel = np.asarray(loop_xy) - centre
    outer_ang = np.arctan2(rel[:, 1], rel[:, 0])
    start = int(np.argmin(outer_ang))
    outer = [(float(outer_ang[m]), loop_ids[m]) for m in np.roll(np.arange(len(loop_ids)), -start)]
    base = outer[0][0]
    inner = sorted(
        (
            (float((t - base) % (2 * np.pi) + base), v)
            for t, v in zip(ring_angles, ring_ids, strict=True)
        ),
    )
    outer = [(t if t >= base else t + 2 * np.pi, v) for t, v in outer]
    outer.append((outer[0][0] + 2 * np.pi, outer[0][1]))
    inner.append((inner[0][0] + 2 * np.pi, inner[0][1]))
    tris, i, j = [], 0, 0
    while i < len(outer) - 1 or j < len(inner) - 1:
        advance_outer = j == len(inner) - 1 or (
            i < len(outer) - 1 and outer[i + 1][0] <= inner[j + 1][0]
        )
        if advance_outer:
            tris.append((outer[i][1], outer[i + 1][1], inner[j][1]))
            i += 1
        else:
            tris.append((outer[i][1], inner[j + 1][1], inner[j][1]))
            j += 1
    return tris


def bracket() -> trimesh.Trimesh:
    """130 x 60 x 35 mm block (base at z = 0) with a pocket and a step (mm)."""
    block = trimesh.creation.box([130.0, 60.0, 35.0]).apply_translation([65.0, 30.0, 17.5])
    pocket = trimesh.creation.box([60.0, 36.0, 30.0]).apply_translation([45.0, 30.0, 35.0])
    step = trimesh.creation.box([40.0, 80.0, 30.0]).apply_translation([130.0, 30.0, 35.0])
    return block.difference(pocket).difference(step)


def tray() -> trimesh.Trimesh:
    """Tray 500 x 350 x 40 mm with 2 mm walls and floor, open at the top (mm)."""
    outer = trimesh.creation.box([500.0, 350.0, 40.0]).apply_translation([0, 0, 20.0])
    inner = trimesh.creation.box([496.0, 346.0, 40.0]).apply_translation([0, 0, 22.0])
    return outer.difference(inner)


def assembly_scene() -> trimesh.Scene:
    """Base plate, a housing on it, a horizontal tank beside it and a lid on the housing."""
    scene = trimesh.Scene()
    scene.add_geometry(
        trimesh.creation.box([1.2, 0.8, 0.04]), "base", transform=_at([0.0, 0.0, 0.02])
    )
    scene.add_geometry(
        trimesh.creation.box([0.40, 0.35, 0.22]), "housing", transform=_at([-0.30, 0.10, 0.15])
    )
    scene.add_geometry(
        trimesh.creation.box([0.46, 0.41, 0.02]), "lid", transform=_at([-0.30, 0.10, 0.27])
    )
    tank = trimesh.creation.cylinder(radius=0.12, height=0.55, sections=48)
    rot = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])
    scene.add_geometry(tank, "tank", transform=_at([0.30, 0.0, 0.16]) @ rot)
    return scene


def crease() -> trimesh.Trimesh:
    """Open sheet 1.0 x 0.8 m (metres): two curved faces meeting at y = 0 at a 50 deg crease."""
    xs = np.linspace(-0.5, 0.5, 101)
    ys = np.linspace(-0.4, 0.4, 81)  # y = 0 is a grid line: the crease is an edge chain
    x, y = np.meshgrid(xs, ys, indexing="ij")
    z = np.tan(np.radians(25.0)) * np.abs(y) + 0.6 * y**2 + 0.08 * (1 - (2 * x) ** 2)
    vertices = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    return trimesh.Trimesh(vertices, grid_faces(len(xs), len(ys)), process=False)


def truck_scene() -> trimesh.Scene:
    """A truck-like body in the cell's Z-up frame (metres): a cab, a closed bed and four
    wheels standing on z = 0, 1.9 m long along x, 0.86 m wide over the wheels, 0.92 m high."""
    scene = trimesh.Scene()
    scene.add_geometry(
        trimesh.creation.box([0.60, 0.70, 0.60]), "cab", transform=_at([0.65, 0.0, 0.62])
    )
    scene.add_geometry(
        trimesh.creation.box([1.30, 0.70, 0.35]), "bed", transform=_at([-0.30, 0.0, 0.495])
    )
    upright = trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])
    for k, (x, y) in enumerate([(0.65, 0.39), (0.65, -0.39), (-0.60, 0.39), (-0.60, -0.39)]):
        wheel = trimesh.creation.cylinder(radius=0.16, height=0.08, sections=32)
        scene.add_geometry(wheel, f"wheel_{k}", transform=_at([x, y, 0.16]) @ upright)
    return scene


def inch_block() -> trimesh.Trimesh:
    """Machined block 5 x 2.5 x 1.4 in with a 3 x 1.5 x 0.2 in pocket in its top (inches)."""
    block = trimesh.creation.box([5.0, 2.5, 1.4]).apply_translation([2.5, 1.25, 0.7])
    pocket = trimesh.creation.box([3.0, 1.5, 0.4]).apply_translation([2.5, 1.25, 1.4])
    return block.difference(pocket)


def _at(xyz) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, 3] = xyz
    return matrix


BOTH_FACES = {"workpiece": {"spray_side": [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]}}

#: name -> (builder, file name, units, config, bar at the 200 gauge points)
_PARTS: dict[str, tuple[Callable, str, str, dict, float]] = {
    "sharp_panel": (sharp_panel, "sharp_panel_mm.obj", "mm", {}, 0.95),
    "perforated": (perforated, "perforated_mm.stl", "mm", {}, 0.90),
    "bracket": (bracket, "bracket_mm.stl", "mm", {}, 0.90),
    "tray": (tray, "tray_mm.stl", "mm", BOTH_FACES, 0.95),
    # the film without a reach cut-off (issue 21) counts the overspray the tank's tilted side
    # passes throw onto the base plate (the old 85 mm reach hid it): the speeds are tuned
    # over the whole part, not only at the seams, as a painter would for an assembly
    "assembly": (assembly_scene, "assembly.glb", "m", {"seam_tuning": {"scope": "all"}}, 0.90),
    "crease": (crease, "crease_m.ply", "m", {}, 0.95),
    "on_edge": (on_edge, "on_edge_sheet.stl", "mm", {}, 0.95),
    "truck": (truck_scene, "truck.glb", "m", {}, 0.95),
    "inch_block": (inch_block, "machined_block.stl", "in", {}, 0.95),
}
CORPUS_NAMES = tuple(_PARTS)
#: issue 21's kinds of public meshes: each plans with no flags to >= 95 % of its painted area
NO_FLAG_KINDS = ("on_edge", "truck", "inch_block", "crease", "perforated")


def write_corpus(directory: str | os.PathLike, names=CORPUS_NAMES) -> list[CorpusPart]:
    """Write the corpus files into ``directory`` (created) and describe them."""
    os.makedirs(directory, exist_ok=True)
    out = []
    for name in names:
        build, filename, units, config, bar = _PARTS[name]
        geometry = build()
        if filename.endswith("_mm.obj"):
            geometry.apply_scale(1e3)
        if filename.endswith(".glb"):  # glTF is Y-up: write the Z-up part as such a file does
            geometry.apply_transform(np.linalg.inv(GLTF_TO_Z_UP))
        path = os.path.join(os.fspath(directory), filename)
        geometry.export(path)
        out.append(CorpusPart(name, path, units, config, bar))
    return out
