"""A corpus of real-world part kinds, made in code and written as the files a user would bring.

Each part is at least as hard as a failure seen with public CAD meshes (issue 14):

``sharp_panel``  sheet-metal panel 1.7 m x 1.0 m with a ridge, a 40 mm bevel strip and bent
                 flanges, exported coarse: long strip triangles, every edge >= 70 mm (OBJ, mm).
``perforated``   tray bottom 356 x 356 x 3.2 mm with 24 round holes of 8-60 mm diameter; the
                 boolean kernel's fan / sliver triangulation around them (STL, mm).
``bracket``      machined block 130 x 60 x 35 mm with a 60 x 36 x 15 mm pocket and a 15 mm step
                 (STL, mm): every face smaller than the 120 mm spray spot.
``tray``         thin-walled tray 500 x 350 x 40 mm (2 mm walls), painted inside and outside:
                 ``spray_side`` +z and -z (STL, mm).
``assembly``     multi-body GLB scene (metres): base plate, housing, horizontal tank, lid,
                 bodies touching and shadowing each other.
``crease``       two doubly-curved faces meeting at a 50 deg character line (PLY, m).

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


@dataclass(frozen=True)
class CorpusPart:
    """One corpus file: where it is, its units, the config it needs and its 200-point bar."""

    name: str
    path: str
    units: str
    config: dict = field(default_factory=dict)
    min_in_tolerance: float = 0.95


def sharp_panel() -> trimesh.Trimesh:
    """Open sheet, metres. Across y: flange 55 deg down | bevel 20 deg | top (ridge +-8 deg
    along x = const at the middle) | flange 35 deg down. Along x only 7 vertex columns
    (283 mm), so faces are long strips as a coarse CAD export leaves them."""
    t8, t20, t35, t55 = (np.tan(np.radians(a)) for a in (8.0, 20.0, 35.0, 55.0))
    # profile across y (y, z), left to right
    ys = [-0.50, -0.40, -0.36, -0.20, 0.0, 0.20, 0.35, 0.50]
    zs = [0.0]
    slopes = [t55, t20, 0.0, t8, -t8, 0.0, -t35]
    for k, s in enumerate(slopes):
        zs.append(zs[-1] + s * (ys[k + 1] - ys[k]))
    xs = np.linspace(-0.85, 0.85, 7)
    x, y = np.meshgrid(xs, ys, indexing="ij")
    z = np.broadcast_to(np.asarray(zs), x.shape)
    vertices = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    return trimesh.Trimesh(vertices, grid_faces(len(xs), len(ys)), process=False)


def perforated() -> trimesh.Trimesh:
    """356 x 356 x 3.2 mm plate minus 24 holes of 8-60 mm diameter (mm), some close to the
    rim and to each other; boolean triangulation (long fans from the few corner vertices)."""
    rng = np.random.default_rng(14)
    plate = trimesh.creation.box([356.0, 356.0, 3.2])
    pitch = 356.0 / 5
    centres = [
        (-178 + pitch * (i + 0.5), -178 + pitch * (j + 0.5)) for i in range(5) for j in range(5)
    ]
    holes = []
    for k, (cx, cy) in enumerate(centres[:24]):
        radius = 4.0 + 26.0 * ((k * 7) % 11) / 10.0
        jitter = rng.uniform(-1, 1, 2) * max(0.0, pitch / 2 - radius - 3.0)
        sections = int(rng.choice([16, 24, 40, 64, 128]))
        cyl = trimesh.creation.cylinder(radius=radius, height=10.0, sections=sections)
        holes.append(cyl.apply_translation([cx + jitter[0], cy + jitter[1], 0.0]))
    return plate.difference(trimesh.util.concatenate(holes))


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
    z = -np.tan(np.radians(25.0)) * np.abs(y) - 0.6 * y**2 + 0.08 * (1 - (2 * x) ** 2)
    vertices = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    return trimesh.Trimesh(vertices, grid_faces(len(xs), len(ys)), process=False)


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
    "assembly": (assembly_scene, "assembly.glb", "m", {}, 0.90),
    "crease": (crease, "crease_m.ply", "m", {}, 0.95),
}
CORPUS_NAMES = tuple(_PARTS)


def write_corpus(directory: str | os.PathLike, names=CORPUS_NAMES) -> list[CorpusPart]:
    """Write the corpus files into ``directory`` (created) and describe them."""
    os.makedirs(directory, exist_ok=True)
    out = []
    for name in names:
        build, filename, units, config, bar = _PARTS[name]
        geometry = build()
        if filename.endswith("_mm.obj"):
            geometry.apply_scale(1e3)
        path = os.path.join(os.fspath(directory), filename)
        geometry.export(path)
        out.append(CorpusPart(name, path, units, config, bar))
    return out
