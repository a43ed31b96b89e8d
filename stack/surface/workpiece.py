"""Workpiece: load a mesh, bring it to metres in the cell frame, repair it, orient it, and
give it the paper's vertex normals (reference §4).

Vertex normals follow the paper, n = sum_i sigma_i n_i over the triangles around a vertex,
with **angle weights**: sigma_i is the triangle's corner angle at the vertex (Thuermer &
Wuethrich). Angle weights, unlike area weights, do not depend on how a CAD exporter happened
to split a face into triangles, which matters on long skinny STL triangles. Only paintable
faces contribute where a vertex has any, so a vertex on the edge between a painted top and an
unpainted side wall gets the top's normal, not a 45 deg blend.

Orientation: every closed (watertight) component is wound outward; every open component
(a sheet) is wound so its area-weighted normal points to the gun side ``spray_side[0]``.
A face is paintable when its normal is within ``max_spray_angle_deg`` of any spray-side
direction (so the bottom and vertical walls of a solid seen from +z are not painted).
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import trimesh
from trimesh.geometry import weighted_vertex_normals

from stack.errors import ConfigError, MeshError
from stack.surface.demo_parts import DEMO_PARTS

#: file unit name -> metres
UNITS_TO_M: dict[str, float] = {"m": 1.0, "mm": 1e-3, "cm": 1e-2, "in": 0.0254}
_TRIMESH_UNITS = {"meters": "m", "millimeters": "mm", "centimeters": "cm", "inches": "in"}
#: largest extent (file units) above which an unlabelled file is guessed to be in mm:
#: paint-cell parts are 0.05-6 m, i.e. 50-6000 in mm, so 20 splits the two cleanly.
GUESS_MM_ABOVE = 20.0
#: edges of paintable faces must be at most this fraction of the spray radius
MAX_EDGE_FRACTION = 0.5
#: refuse to subdivide into more faces than this: a real part refined to half the spray radius
#: has thousands to a few hundred thousand; millions mean wrong units or a tiny spray radius
MAX_SUBDIVIDED_FACES = 5_000_000
_ESTIMATE_MAX_TRIANGLES = 1_000_000  # memory bound of estimate_refined_faces' simulation
DEFAULT_MAX_SPRAY_ANGLE_DEG = 80.0
#: a triangle whose height is below this fraction of its longest edge is a needle
NEEDLE_RATIO = 1e-3


class UnitsGuessWarning(UserWarning):
    """The file's units were guessed from its size; pass ``units=`` to silence."""


@dataclass(frozen=True)
class Workpiece:
    """A repaired, oriented workpiece in the cell frame (metres).

    ``face_normals`` / ``vertex_normals`` point outward (solids) or to the gun (sheets);
    ``paintable_faces`` marks the faces the gun should cover; ``repairs`` counts what the
    loader fixed (merged_vertices, degenerate_faces, duplicate_faces, winding_flips,
    orientation_flips, subdivided_faces); ``notes`` are human-readable remarks (units guess...).
    """

    mesh: trimesh.Trimesh
    vertex_normals: np.ndarray  # (V, 3) unit, angle-weighted
    face_normals: np.ndarray  # (F, 3) unit
    paintable_faces: np.ndarray  # (F,) bool
    name: str
    source: str
    source_units: str
    closed: bool
    spray_side: np.ndarray  # (k, 3) unit directions from the part towards the gun
    repairs: dict[str, int] = field(default_factory=dict)
    notes: tuple[str, ...] = ()

    @property
    def face_areas_m2(self) -> np.ndarray:
        return self.mesh.area_faces

    @property
    def paintable_area_m2(self) -> float:
        return float(self.mesh.area_faces[self.paintable_faces].sum())

    def summary(self) -> dict:
        """JSON-ready description for CLIs and reports."""
        return {
            "name": self.name,
            "source": self.source,
            "source_units": self.source_units,
            "vertices": int(len(self.mesh.vertices)),
            "faces": int(len(self.mesh.faces)),
            "paintable_faces": int(self.paintable_faces.sum()),
            "paintable_area_m2": round(self.paintable_area_m2, 6),
            "closed": self.closed,
            "extents_m": [round(float(e), 6) for e in self.mesh.extents],
            "repairs": dict(self.repairs),
            "notes": list(self.notes),
        }


def load_workpiece(
    spec: str | os.PathLike,
    units: str | None = None,
    pose=None,
    spray_side=(0.0, 0.0, 1.0),
    max_spray_angle_deg: float = DEFAULT_MAX_SPRAY_ANGLE_DEG,
    spray_radius_m: float | None = None,
    subdivide: bool | str = "auto",
    occlusion: bool | str = False,
    max_faces: int = MAX_SUBDIVIDED_FACES,
) -> Workpiece:
    """Load ``spec`` (a mesh file trimesh reads, or ``demo:NAME``) as a :class:`Workpiece`.

    ``units``: "mm", "m", "cm", "in", or None to take them from file metadata (glTF is
    metres) or guess from the extents (announced with :class:`UnitsGuessWarning` and a note).
    ``pose``: see :func:`pose_matrix`; applied after conversion to metres.
    ``spray_side``: (3,) or (k, 3) directions, in the cell frame, from the part to the gun.
    ``spray_radius_m``: if given, paintable edges longer than ``MAX_EDGE_FRACTION`` of it
    are refined until short enough when ``subdivide`` is True or "auto" (the default; the
    refinement is announced in a note) and refused when it is False; refinement that would
    make more than ``max_faces`` faces is refused.
    ``occlusion``: also drop faces whose centroid cannot see the gun along any spray-side
    direction (ray cast; for undercuts and parts shadowing each other); "auto" does so when
    the file holds several bodies (a scene or disconnected components).
    """
    spec = os.fspath(spec)
    notes: list[str] = []
    if spec.startswith("demo:"):
        key = spec[5:]
        if key not in DEMO_PARTS:
            choices = ", ".join(f"demo:{k}" for k in DEMO_PARTS)
            raise MeshError(f"{spec}: unknown demo part (choose from {choices})")
        mesh, file_units, name = DEMO_PARTS[key](), "m", key
    else:
        mesh, file_units = _read_mesh(spec)
        name = os.path.splitext(os.path.basename(spec))[0]
    if units is None:
        units, note = _resolve_units(spec, mesh, file_units)
        if note:
            notes.append(note)
    return workpiece_from_mesh(
        mesh,
        units=units,
        pose=pose,
        spray_side=spray_side,
        max_spray_angle_deg=max_spray_angle_deg,
        spray_radius_m=spray_radius_m,
        subdivide=subdivide,
        occlusion=occlusion,
        max_faces=max_faces,
        name=name,
        source=spec,
        notes=notes,
    )


def workpiece_from_mesh(
    mesh: trimesh.Trimesh,
    units: str = "m",
    pose=None,
    spray_side=(0.0, 0.0, 1.0),
    max_spray_angle_deg: float = DEFAULT_MAX_SPRAY_ANGLE_DEG,
    spray_radius_m: float | None = None,
    subdivide: bool | str = "auto",
    occlusion: bool | str = False,
    max_faces: int = MAX_SUBDIVIDED_FACES,
    name: str = "mesh",
    source: str = "<memory>",
    notes: Sequence[str] = (),
) -> Workpiece:
    """Validate, repair, place and orient an in-memory mesh (see :func:`load_workpiece`)."""
    notes = list(notes)
    if subdivide not in (True, False, "auto") or occlusion not in (True, False, "auto"):
        raise ConfigError(
            f"subdivide and occlusion must be true, false or 'auto', got {subdivide!r}, "
            f"{occlusion!r}"
        )
    if units not in UNITS_TO_M:
        raise ConfigError(f"{source}: unknown units {units!r} (use one of {list(UNITS_TO_M)})")
    transform = pose_matrix(pose)
    sides = _unit_directions(spray_side, source)
    if not 0.0 < max_spray_angle_deg <= 90.0:
        raise ConfigError(f"max_spray_angle_deg must be in (0, 90], got {max_spray_angle_deg}")

    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0 or len(vertices) == 0:
        raise MeshError(f"{source}: empty mesh (no triangles)")
    bad = int((~np.isfinite(vertices).all(axis=1)).sum())
    if bad:
        raise MeshError(f"{source}: mesh has {bad} vertices with NaN/inf coordinates")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshError(f"{source}: not a valid mesh (faces index missing vertices)")

    vertices = trimesh.transform_points(vertices * UNITS_TO_M[units], transform)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    repairs = _repair(mesh, source)
    repairs["orientation_flips"], closed = _orient(mesh, sides[0])
    if not closed:
        notes.append("open sheet: normals oriented towards the spray side")

    normals, repairs["needle_normals"] = robust_face_normals(mesh)
    if repairs["needle_normals"]:
        notes.append(
            f"{repairs['needle_normals']} needle triangles (height < {NEEDLE_RATIO:.1%} of their "
            "length, float-rounded normals) take their neighbours' normal"
        )
    paintable = _paintable(normals, sides, max_spray_angle_deg)
    repairs["subdivided_faces"] = 0
    if spray_radius_m is not None:
        if not spray_radius_m > 0:
            raise ConfigError(f"spray_radius_m must be > 0, got {spray_radius_m}")
        max_edge = MAX_EDGE_FRACTION * spray_radius_m
        longest = _longest_edge(mesh, paintable)
        if longest > max_edge * (1 + 1e-9):
            if not subdivide:
                raise MeshError(
                    f"{source}: mesh too coarse for the {spray_radius_m * 1e3:.0f} mm spray "
                    f"radius (longest edge {longest * 1e3:.1f} mm > {max_edge * 1e3:.1f} mm); "
                    "refinement is switched off (subdivide=False)"
                )
            n_before = len(mesh.faces)
            _check_subdivision_size(mesh, paintable, max_edge, max_faces, units, source)
            try:
                mesh, parent = refine_long_edges(mesh, max_edge, paintable, max_faces=max_faces)
            except MeshError as exc:
                raise MeshError(f"{source}: {exc}{_units_hint(mesh, units)}") from None
            paintable = paintable[parent]
            normals = normals[parent]
            repairs["subdivided_faces"] = len(mesh.faces) - n_before
            how = "refined automatically" if subdivide == "auto" else "subdivided"
            notes.append(
                f"{how}: longest edge {longest * 1e3:.1f} mm > {max_edge * 1e3:.1f} mm, "
                f"split to edges <= {max_edge * 1e3:.1f} mm ({n_before} -> {len(mesh.faces)} "
                "faces)"
            )
    if occlusion == "auto":
        bodies = int(mesh.body_count) if len(mesh.faces) else 0
        occlusion = bodies > 1
    if occlusion:
        before = paintable.copy()
        paintable = paintable & _visible(mesh, normals, sides, max_spray_angle_deg)
        hidden = before & ~paintable
        if hidden.any():
            notes.append(
                f"{int(hidden.sum())} faces ({mesh.area_faces[hidden].sum():.4g} m^2) facing "
                "the gun are hidden by other parts of the workpiece: not painted"
            )
    if not paintable.any():
        raise MeshError(
            f"{source}: no face is within {max_spray_angle_deg:g} deg of the spray side "
            f"{np.round(sides, 3).tolist()}"
        )

    return Workpiece(
        mesh=mesh,
        vertex_normals=angle_weighted_vertex_normals(mesh, paintable, normals),
        face_normals=normals,
        paintable_faces=paintable,
        name=name,
        source=source,
        source_units=units,
        closed=closed,
        spray_side=sides,
        repairs=repairs,
        notes=tuple(notes),
    )


def pose_matrix(pose) -> np.ndarray:
    """4x4 homogeneous transform from None (identity), a 4x4 array, a 6-sequence
    (x, y, z [m], roll, pitch, yaw [rad]; fixed axes, R = Rz(yaw) Ry(pitch) Rx(roll)),
    or a mapping with ``xyz`` and ``rpy`` [rad] or ``rpy_deg``."""
    if pose is None:
        return np.eye(4)
    if isinstance(pose, Mapping):
        unknown = set(pose) - {"xyz", "rpy", "rpy_deg"}
        if unknown or ("rpy" in pose and "rpy_deg" in pose):
            raise ConfigError(f"pose: use keys xyz and rpy or rpy_deg, got {sorted(pose)}")
        rpy = np.radians(pose["rpy_deg"]) if "rpy_deg" in pose else pose.get("rpy", (0, 0, 0))
        pose = [*np.asarray(pose.get("xyz", (0, 0, 0)), float).ravel(), *np.ravel(rpy)]
    arr = np.asarray(pose, dtype=float)
    if arr.shape == (6,):
        matrix = trimesh.transformations.euler_matrix(*arr[3:], axes="sxyz")
        matrix[:3, 3] = arr[:3]
        return matrix
    if arr.shape != (4, 4) or not np.isfinite(arr).all():
        raise ConfigError(f"pose must be a 4x4 matrix or x y z roll pitch yaw, got {arr.shape}")
    rot = arr[:3, :3]
    if not np.allclose(arr[3], [0, 0, 0, 1]) or not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6):
        raise ConfigError("pose: 4x4 matrix is not a rigid transform")
    if np.linalg.det(rot) < 0:
        raise ConfigError("pose: 4x4 matrix is a reflection, not a rotation")
    return arr


def angle_weighted_vertex_normals(
    mesh: trimesh.Trimesh, face_mask=None, face_normals=None
) -> np.ndarray:
    """Paper's n = sum sigma_i n_i with sigma_i = corner angles; faces in ``face_mask`` win.

    Vertices touching any masked face use only those faces; others use all faces.
    ``face_normals`` (default: the mesh's) e.g. from :func:`robust_face_normals`.
    """
    fn = np.asarray(mesh.face_normals if face_normals is None else face_normals)
    all_faces = weighted_vertex_normals(len(mesh.vertices), mesh.faces, fn, mesh.face_angles)
    if face_mask is None or np.all(face_mask):
        return all_faces
    m = np.asarray(face_mask, bool)
    masked = weighted_vertex_normals(len(mesh.vertices), mesh.faces[m], fn[m], mesh.face_angles[m])
    touched = np.zeros(len(mesh.vertices), bool)
    touched[mesh.faces[m].ravel()] = True
    return np.where(touched[:, None], masked, all_faces)


def robust_face_normals(mesh: trimesh.Trimesh, iterations: int = 8) -> tuple[np.ndarray, int]:
    """Face normals where needle triangles (height below ``NEEDLE_RATIO`` of the longest edge)
    take the area-weighted normal of their non-needle neighbours: a needle's own normal is
    float rounding of three nearly collinear points (a CAD fan written to float32 STL), and
    one wrong normal cuts a face in two for segmentation or makes it unpaintable.
    Returns (normals, needles replaced)."""
    normals = np.array(mesh.face_normals)
    tri = mesh.triangles
    longest = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    area = mesh.area_faces
    bad = 2.0 * area < NEEDLE_RATIO * longest**2
    if not bad.any():
        return normals, 0
    a, b = mesh.face_adjacency.T
    replaced = 0
    for _ in range(iterations):
        acc = np.zeros_like(normals)
        for x, y in ((a, b), (b, a)):
            sel = bad[x] & ~bad[y]
            np.add.at(acc, x[sel], normals[y[sel]] * area[y[sel], None])
        norm = np.linalg.norm(acc, axis=1)
        fixed = bad & (norm > 0)
        if not fixed.any():
            break
        normals[fixed] = acc[fixed] / norm[fixed, None]
        replaced += int(fixed.sum())
        bad &= ~fixed
    return normals, replaced


def refine_long_edges(
    mesh: trimesh.Trimesh,
    max_edge_m: float,
    face_mask=None,
    max_iter=16,
    max_faces: int | None = MAX_SUBDIVIDED_FACES,
):
    """Split every edge longer than ``max_edge_m`` (of faces in ``face_mask``) at its midpoint.

    Conforming (both faces on a split edge are split: 1, 2 or 3 marked edges give 2, 3 or 4
    children), so watertight meshes stay watertight; ``trimesh.remesh.subdivide_to_size``
    leaves T-junctions. Returns (new mesh, parent face index per new face). A round that
    would make more than ``max_faces`` faces (None: no limit) raises :class:`MeshError`
    before allocating them.
    """
    vertices = np.array(mesh.vertices)
    faces = np.array(mesh.faces)
    parent = np.arange(len(faces))
    mask = np.ones(len(faces), bool) if face_mask is None else np.asarray(face_mask, bool)
    for round_ in range(max_iter):
        corners = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 3, 2)
        edges, inverse = np.unique(
            np.sort(corners.reshape(-1, 2), axis=1), axis=0, return_inverse=True
        )
        inverse = inverse.reshape(-1, 3)
        length = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
        wanted = np.zeros(len(edges), bool)
        wanted[inverse[mask].ravel()] = True
        split = wanted & (length > max_edge_m)
        if not split.any():
            break
        marked = split[inverse]  # (F, 3): edge j joins corner j and j+1
        count = marked.sum(axis=1)
        n_next = len(faces) + int(count.sum())
        if max_faces is not None and n_next > max_faces:
            raise MeshError(
                f"subdividing to edges <= {max_edge_m * 1e3:.1f} mm needs more than "
                f"{max_faces:,} faces (the limit): {n_next:,} after round {round_ + 1} of up to "
                f"{max_iter}, longest edge still {length[split].max() * 1e3:.1f} mm"
            )
        mid_index = np.full(len(edges), -1)
        mid_index[split] = len(vertices) + np.arange(split.sum())
        vertices = np.vstack([vertices, vertices[edges[split]].mean(axis=1)])
        # roll each face so its pattern is canonical: 1 mark -> edge 0; 2 marks -> edge 2 free
        roll = np.where(count == 1, np.argmax(marked, axis=1), 0)
        roll = np.where(count == 2, (np.argmin(marked, axis=1) + 1) % 3, roll)
        idx = (np.arange(3)[None, :] + roll[:, None]) % 3
        f = np.take_along_axis(faces, idx, axis=1)
        m = np.take_along_axis(mid_index[inverse], idx, axis=1)
        a, b, c = f.T
        mab, mbc, mca = m.T
        pieces = [
            (count == 0, [np.column_stack([a, b, c])]),
            (count == 1, [np.column_stack([a, mab, c]), np.column_stack([mab, b, c])]),
            (
                count == 2,
                [
                    np.column_stack([mab, b, mbc]),
                    np.column_stack([a, mab, mbc]),
                    np.column_stack([a, mbc, c]),
                ],
            ),
            (
                count == 3,
                [
                    np.column_stack([a, mab, mca]),
                    np.column_stack([mab, b, mbc]),
                    np.column_stack([mca, mbc, c]),
                    np.column_stack([mab, mbc, mca]),
                ],
            ),
        ]
        new_faces, new_parent, new_mask = [], [], []
        for sel, tris in pieces:
            for tri in tris:
                new_faces.append(tri[sel])
                new_parent.append(parent[sel])
                new_mask.append(mask[sel])
        faces = np.concatenate(new_faces)
        parent = np.concatenate(new_parent)
        mask = np.concatenate(new_mask)
    return trimesh.Trimesh(vertices, faces, process=False), parent


def estimate_refined_faces(
    mesh: trimesh.Trimesh,
    max_edge_m: float,
    face_mask=None,
    max_iter: int = 16,
    stop_above: float | None = MAX_SUBDIVIDED_FACES,
) -> tuple[float, bool]:
    """How many faces :func:`refine_long_edges` would make, without building the mesh.

    An edge is split iff it is longer than ``max_edge_m``, so a marked face's children depend
    on its shape alone: while even its shortest edge is too long it splits into four similar
    halves (counted as a power of 4), and only the rest is simulated, per face, on triangle
    coordinates. Exact for faces in ``face_mask``; other faces count once (they also split
    where they share an edge with a marked face, so this is a slight underestimate there).
    Returns (faces, complete); counting stops, incomplete (a lower bound), once that bound
    passes ``stop_above`` or the simulation would hold too many triangles in memory.
    """
    mask = np.ones(len(mesh.faces), bool) if face_mask is None else np.asarray(face_mask, bool)
    done = float(len(mesh.faces) - mask.sum())
    tri = np.asarray(mesh.triangles, float)[mask]
    tri = tri - tri.mean(axis=1, keepdims=True)  # only the shape matters
    shortest = np.linalg.norm(tri - np.roll(tri, -1, axis=1), axis=2).min(axis=1)
    with np.errstate(divide="ignore"):
        k0 = np.where(shortest > max_edge_m, np.ceil(np.log2(shortest / max_edge_m)), 0.0)
    k0 = np.minimum(k0, max_iter)
    weight = 4.0**k0
    depth = k0.astype(int)
    tri = tri / (2.0**k0)[:, None, None]
    while len(tri):
        length = np.linalg.norm(tri - np.roll(tri, -1, axis=1), axis=2)  # edge j: j -> j+1
        marked = (length > max_edge_m) & (depth < max_iter)[:, None]
        count = marked.sum(axis=1)
        leaf = count == 0
        done += float(weight[leaf].sum())
        at_least = done + float((weight * (count + 1))[~leaf].sum())
        if stop_above is not None and at_least > stop_above:
            return at_least, False
        if int((count + 1)[~leaf].sum()) > _ESTIMATE_MAX_TRIANGLES:
            return at_least, False  # bound the memory; refine_long_edges checks as it goes
        if leaf.all():
            break
        tri, marked, count = tri[~leaf], marked[~leaf], count[~leaf]
        weight, depth = weight[~leaf], depth[~leaf] + 1
        roll = np.where(count == 1, np.argmax(marked, axis=1), 0)
        roll = np.where(count == 2, (np.argmin(marked, axis=1) + 1) % 3, roll)
        idx = (np.arange(3)[None, :] + roll[:, None]) % 3
        t = np.take_along_axis(tri, idx[:, :, None], axis=1)
        a, b, c = t[:, 0], t[:, 1], t[:, 2]
        mab, mbc, mca = (a + b) / 2, (b + c) / 2, (c + a) / 2
        children = {
            1: [(a, mab, c), (mab, b, c)],
            2: [(mab, b, mbc), (a, mab, mbc), (a, mbc, c)],
            3: [(a, mab, mca), (mab, b, mbc), (mca, mbc, c), (mab, mbc, mca)],
        }
        new_tri, new_weight, new_depth = [], [], []
        for n, pieces in children.items():
            sel = count == n
            for corners in pieces:
                new_tri.append(np.stack([p[sel] for p in corners], axis=1))
                new_weight.append(weight[sel])
                new_depth.append(depth[sel])
        tri = np.concatenate(new_tri)
        weight = np.concatenate(new_weight)
        depth = np.concatenate(new_depth)
    return done, True


# ----------------------------------------------------------------------------- internals


def _read_mesh(path: str) -> tuple[trimesh.Trimesh, str | None]:
    if not os.path.exists(path):
        raise MeshError(f"{path}: file not found")
    if os.path.isdir(path):
        raise MeshError(f"{path}: is a directory, not a mesh file")
    try:
        loaded = trimesh.load(path, process=False)
    except Exception as exc:  # trimesh raises anything from ValueError to KeyError
        detail = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:120]
        if isinstance(exc, ImportError):  # trimesh fell back to a text decoder it lacks
            detail = "unrecognised binary content"
        raise MeshError(f"{path}: not a readable mesh ({detail})") from exc
    file_units = _TRIMESH_UNITS.get(str(getattr(loaded, "units", None) or "").lower())
    if isinstance(loaded, trimesh.Scene):
        parts = loaded.dump()
        meshes = [g for g in parts if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        if not meshes:
            if any(not isinstance(g, trimesh.Trimesh) for g in parts):
                kinds = sorted({type(g).__name__ for g in parts})
                raise MeshError(f"{path}: not a surface mesh (contains {', '.join(kinds)})")
            raise MeshError(f"{path}: empty mesh (no triangles)")
        loaded = trimesh.util.concatenate(meshes) if len(meshes) > 1 else meshes[0]
    if not isinstance(loaded, trimesh.Trimesh):
        raise MeshError(f"{path}: not a surface mesh (contains {type(loaded).__name__})")
    return loaded, file_units


def _resolve_units(spec: str, mesh: trimesh.Trimesh, file_units: str | None):
    if file_units is not None:
        return file_units, None
    ext = os.path.splitext(spec)[1].lower()
    if ext in (".glb", ".gltf"):
        return "m", None  # glTF is metres by specification
    finite = np.asarray(mesh.vertices)[np.isfinite(mesh.vertices).all(axis=1)]
    extent = float(np.ptp(finite, axis=0).max()) if len(finite) else 0.0
    units = "mm" if extent > GUESS_MM_ABOVE else "m"
    note = (
        f"{spec}: units guessed as {units} from the largest extent {extent:.4g} "
        f"(pass units= to override)"
    )
    warnings.warn(note, UnitsGuessWarning, stacklevel=3)
    return units, note


def _unit_directions(spray_side, source: str) -> np.ndarray:
    sides = np.atleast_2d(np.asarray(spray_side, dtype=float))
    if sides.ndim != 2 or sides.shape[1] != 3 or len(sides) == 0:
        raise ConfigError(f"spray_side must be a 3-vector or a list of them, got {sides.shape}")
    norms = np.linalg.norm(sides, axis=1)
    if not np.isfinite(sides).all() or (norms < 1e-12).any():
        raise ConfigError(f"spray_side has a zero or non-finite direction: {sides.tolist()}")
    return sides / norms[:, None]


def _repair(mesh: trimesh.Trimesh, source: str) -> dict[str, int]:
    """Merge duplicate vertices, drop degenerate and duplicate faces, fix winding (in place)."""
    used = len(np.unique(mesh.faces))
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    merged = used - len(np.unique(mesh.faces))
    keep = mesh.nondegenerate_faces()
    degenerate = int((~keep).sum())
    mesh.update_faces(keep)
    unique = np.zeros(len(mesh.faces), bool)
    unique[mesh.unique_faces()] = True
    duplicate = int((~unique).sum())
    mesh.update_faces(unique)
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0:
        raise MeshError(f"{source}: empty mesh (all {degenerate} triangles are degenerate)")
    before = mesh.face_normals.copy()
    trimesh.repair.fix_winding(mesh)
    flips = int((np.einsum("ij,ij->i", before, mesh.face_normals) < 0).sum())
    return {
        "merged_vertices": merged,
        "degenerate_faces": degenerate,
        "duplicate_faces": duplicate,
        "winding_flips": flips,
    }


def _orient(mesh: trimesh.Trimesh, gun_side: np.ndarray) -> tuple[int, bool]:
    """Closed components outward, open ones towards ``gun_side``; returns (flips, all closed)."""
    n_faces = len(mesh.faces)
    label = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=n_faces)
    boundary = trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1)
    is_open = np.zeros(label.max() + 1, bool)
    is_open[label[mesh.edges_face[boundary]]] = True
    tri = mesh.triangles
    signed_volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6.0
    volume = np.bincount(label, signed_volume)
    facing = np.bincount(label, (mesh.face_normals * mesh.area_faces[:, None]) @ gun_side)
    flip_comp = np.where(is_open, facing < 0, volume < 0)
    flip = flip_comp[label]
    if flip.any():
        faces = mesh.faces.copy()
        faces[flip] = faces[flip][:, ::-1]
        mesh.faces = faces
    return int(flip.sum()), not bool(is_open.any())


def _paintable(face_normals: np.ndarray, sides: np.ndarray, max_angle_deg: float) -> np.ndarray:
    cos_max = np.cos(np.radians(max_angle_deg))
    return (face_normals @ sides.T >= cos_max - 1e-12).any(axis=1)


def _visible(mesh: trimesh.Trimesh, normals, sides: np.ndarray, max_angle_deg: float):
    """Faces whose centroid has a free line of sight along some spray-side direction."""
    cos_max = np.cos(np.radians(max_angle_deg))
    seen = np.zeros(len(mesh.faces), bool)
    eps = 1e-6 * max(float(mesh.scale), 1.0)
    for side in sides:
        cand = np.flatnonzero((normals @ side >= cos_max - 1e-12) & ~seen)
        if len(cand):
            origins = mesh.triangles_center[cand] + eps * normals[cand]
            hit = mesh.ray.intersects_any(origins, np.tile(side, (len(cand), 1)))
            seen[cand[~hit]] = True
    return seen


def _check_subdivision_size(
    mesh: trimesh.Trimesh, face_mask, max_edge: float, max_faces: int, units: str, source: str
) -> None:
    """Refuse, before allocating anything, a subdivision that would exceed ``max_faces``."""
    # count on past the limit (the memory bound still applies) to say how far off it is
    estimate, complete = estimate_refined_faces(mesh, max_edge, face_mask, stop_above=None)
    estimate = max(estimate, len(mesh.faces))
    if estimate > max_faces:
        size = f"about {estimate:.3g}" if complete else f"more than {estimate:.3g}"
        raise MeshError(
            f"{source}: subdividing to edges <= {max_edge * 1e3:.1f} mm would make {size} "
            f"faces (limit {max_faces:,}){_units_hint(mesh, units)}"
        )


def _units_hint(mesh: trimesh.Trimesh, units: str) -> str:
    extents = " x ".join(f"{e:.3g}" for e in mesh.extents)
    return (
        f"; the part measures {extents} m with the file read in {units}: check the units "
        "(workpiece.units / --units) and the spray radius"
    )


def _longest_edge(mesh: trimesh.Trimesh, face_mask: np.ndarray) -> float:
    tri = mesh.triangles[face_mask]
    if len(tri) == 0:
        return 0.0
    return float(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max())
