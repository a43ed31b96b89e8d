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

Spray sides chosen from the part (``spray_side="auto"``, :func:`choose_spray_sides`): the
views that see its large faces. Face normals are clustered by area (greedy: the densest
direction, then every face within ``VIEW_CLUSTER_DEG`` of it, repeated on the rest); a
cluster's view is its area-weighted mean normal (snapped to a cell axis within ``SNAP_DEG``).
A closed sheet (two opposite clusters holding ``THIN_SHEET_AREA`` of its area) gets its two
faces; an open sheet its one face; a solid every cluster with ``LARGE_VIEW_FRACTION`` of the
largest one's area and more than the spray spot's, but those looking at the fixture.
``fixture_side`` is the direction from the part to what holds it: "auto" is -z (the part rests
on its bottom) for a solid and none for a sheet (it stands in a rack or hangs); "none" paints
every large face.

Units and up-axis: glTF/GLB is metres and Y-up by specification (trimesh keeps the file's
axes), so it is turned to the cell's Z-up (file +Y to +Z, +Z to -Y). STL, OBJ and PLY carry no
units: unless given, they are the one reading among mm, in and m that makes the part larger
than the spray spot and no larger than the workspace (``DEFAULT_WORKSPACE_M`` without a
robot); none or several such readings are refused, asking for the units.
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
#: readings tried for a file without units (cm only when asked: CAD exports rarely use it)
GUESS_UNITS = ("mm", "in", "m")
#: the largest part (m, largest extent) one robot paints when no robot is given: a paint
#: robot of about 1.25 m reach painting around its base
DEFAULT_WORKSPACE_M = 2.5
#: the spray spot (m, diameter) a part must exceed when no spray radius is given
DEFAULT_SPOT_M = 0.12
#: glTF's Y-up frame to the cell's Z-up: (x, y, z) -> (x, -z, y), a +90 deg turn about x
GLTF_TO_Z_UP = np.array([[1.0, 0, 0, 0], [0, 0, -1.0, 0], [0, 1.0, 0, 0], [0, 0, 0, 1.0]])
#: spray-side choice (see the module doc)
VIEW_CLUSTER_DEG = 45.0
LARGE_VIEW_FRACTION = 0.5
SNAP_DEG = 10.0
#: a closed part whose two largest clusters look opposite ways and hold this share of its
#: area is a sheet (a perforated plate's rim and hole walls are the rest)
THIN_SHEET_AREA = 0.8
#: a spray side seeing less than this share of what the best single side sees is noted
SMALL_VIEW_FRACTION = 0.5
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
class SpraySide:
    """One view the part is painted from: its direction (part to gun, cell frame), a label
    ("+z" or the rounded vector) and the area (m^2) of the faces asked about (paintable, or
    painted) that face it most."""

    direction: tuple[float, float, float]
    label: str
    area_m2: float

    def to_json(self) -> dict:
        return {
            "direction": [round(c, 6) for c in self.direction],
            "label": self.label,
            "area_m2": round(self.area_m2, 6),
        }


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
    #: how the units and the spray sides were decided: one line each for the user
    units_line: str = ""
    sides_reason: str = ""

    def sides(self, faces=None) -> list[SpraySide]:
        """The spray sides used, each with the area of ``faces`` (a mask; default: the
        paintable faces) that faces it most."""
        faces = self.paintable_faces if faces is None else np.asarray(faces, bool)
        owner = np.argmax(self.face_normals @ self.spray_side.T, axis=1)
        area = np.bincount(
            owner[faces], self.mesh.area_faces[faces], minlength=len(self.spray_side)
        )
        return [
            SpraySide(tuple(float(c) for c in d), side_label(d), float(a))
            for d, a in zip(self.spray_side, area, strict=True)
        ]

    def sides_line(self, faces=None) -> str:
        """The sides with their areas and how they were decided, in one line."""
        areas = ", ".join(f"{side.label} {side.area_m2:.4g} m^2" for side in self.sides(faces))
        return f"{areas} ({self.sides_reason})"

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
            "spray_sides": [side.to_json() for side in self.sides()],
            "units_line": self.units_line,
            "sides_line": self.sides_line(),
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
    fixture_side="auto",
    workspace_m=None,
) -> Workpiece:
    """Load ``spec`` (a mesh file trimesh reads, or ``demo:NAME``) as a :class:`Workpiece`.

    ``units``: "mm", "m", "cm", "in", or None to take them from file metadata (glTF is
    metres) or guess them from the part's size (:func:`guess_units`: the one reading larger
    than the spray spot and within ``workspace_m``, a float or a callable giving it, default
    ``DEFAULT_WORKSPACE_M``; announced with :class:`UnitsGuessWarning` and a note).
    glTF/GLB is turned from its Y-up to the cell's Z-up.
    ``pose``: see :func:`pose_matrix`; applied after conversion to metres.
    ``spray_side``: (3,) or (k, 3) directions, in the cell frame, from the part to the gun,
    or "auto" to choose them from the part (:func:`choose_spray_sides`, with
    ``fixture_side``: "auto", "none" or a direction from the part to its fixture).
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
    y_up = False
    if spec.startswith("demo:"):
        key = spec[5:]
        if key not in DEMO_PARTS:
            choices = ", ".join(f"demo:{k}" for k in DEMO_PARTS)
            raise MeshError(f"{spec}: unknown demo part (choose from {choices})")
        mesh, file_units, name = DEMO_PARTS[key](), "m", key
        units_line = f"{units} (given)" if units else "m (a demo part, made in metres)"
    else:
        mesh, file_units, y_up = _read_mesh(spec)
        name = os.path.splitext(os.path.basename(spec))[0]
    axes_note = " and Y-up: file +Y turned to the cell's +Z" if y_up else ""
    if spec.startswith("demo:"):
        units = units or "m"
    elif units is not None:
        units_line = f"{units} (given){axes_note}"
    elif file_units is not None:
        units, units_line = file_units, f"{file_units} (from the file{axes_note})"
    else:
        spot = DEFAULT_SPOT_M if spray_radius_m is None else 2.0 * spray_radius_m
        units, units_line = guess_units(spec, _largest_extent(mesh), spot, workspace_m)
        notes.append(f"{spec}: units {units_line}")
        warnings.warn(notes[-1], UnitsGuessWarning, stacklevel=2)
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
        fixture_side=fixture_side,
        units_line=units_line,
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
    fixture_side="auto",
    units_line: str | None = None,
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
    auto = isinstance(spray_side, str)
    if auto and spray_side != "auto":
        raise ConfigError(f"spray_side must be 'auto', a direction or a list, got {spray_side!r}")
    sides = np.array([[0.0, 0.0, 1.0]]) if auto else _unit_directions(spray_side, source)
    fixture = _fixture(fixture_side)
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
    if auto:
        provisional, _ = robust_face_normals(mesh)
        radius = DEFAULT_SPOT_M / 2 if spray_radius_m is None else spray_radius_m
        sides, side_how = choose_spray_sides(mesh, provisional, closed, fixture, radius)
        repairs["orientation_flips"] += _orient(mesh, sides[0])[0]
    else:
        side_how = "given"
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
    notes += small_view_notes(mesh, normals, sides, max_spray_angle_deg)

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
        units_line=units_line or f"{units} (given)",
        sides_reason=side_how,
    )


def guess_units(spec: str, extent: float, spot_m: float, workspace_m=None) -> tuple[str, str]:
    """Units of a file without any: the one reading in ``GUESS_UNITS`` that makes the part's
    largest ``extent`` (file units) larger than the spray spot ``spot_m`` (diameter, m) and no
    larger than the workspace (m; a float or a callable giving it, default
    ``DEFAULT_WORKSPACE_M``). Returns (units, one line naming them and those ruled out);
    none or several readings are refused (MeshError) asking for the units."""
    if workspace_m is None:
        workspace_m = DEFAULT_WORKSPACE_M
    elif callable(workspace_m):
        workspace_m = float(workspace_m())
    fits, ruled_out = [], []
    for units in GUESS_UNITS:
        size = extent * UNITS_TO_M[units]
        if size <= spot_m:
            ruled_out.append(
                f"{units} ({_length(size)}: not larger than the {spot_m * 1e3:.0f} mm spray spot)"
            )
        elif size > workspace_m:
            ruled_out.append(
                f"{units} ({_length(size)}: larger than the {workspace_m:.3g} m workspace)"
            )
        else:
            fits.append(units)
    if len(fits) != 1:
        readings = ", ".join(f"{u}: {_length(extent * UNITS_TO_M[u])}" for u in GUESS_UNITS)
        why = "no reading fits" if not fits else f"{' and '.join(fits)} both fit"
        raise MeshError(
            f"{spec}: the file has no units and its size does not tell them ({why}: largest "
            f"extent {extent:.4g} reads as {readings}); pass --units (workpiece.units)"
        )
    units = fits[0]
    return units, (
        f"{units} (guessed: the part is {_length(extent * UNITS_TO_M[units])} across; ruled out "
        f"{', '.join(ruled_out)}; --units / workpiece.units to override)"
    )


def _length(m: float) -> str:
    return f"{m * 1e3:.3g} mm" if m < 1.0 else f"{m:.3g} m"


def _largest_extent(mesh: trimesh.Trimesh) -> float:
    finite = np.asarray(mesh.vertices)[np.isfinite(mesh.vertices).all(axis=1)]
    return float(np.ptp(finite, axis=0).max()) if len(finite) else 0.0


def side_label(direction) -> str:
    """'+z', '-y', ... for a cell axis, else the direction rounded to 2 decimals."""
    d = np.asarray(direction, float)
    k = int(np.argmax(np.abs(d)))
    if abs(d[k]) > 1.0 - 1e-9:
        return ("+" if d[k] > 0 else "-") + "xyz"[k]
    return "[" + ", ".join(f"{c:.2f}" for c in d) + "]"


def _fixture(fixture_side):
    """None (no fixture), "auto" or a unit direction from the part to its fixture."""
    if isinstance(fixture_side, str):
        if fixture_side not in ("auto", "none"):
            raise ConfigError(
                f"fixture_side must be 'auto', 'none' or a direction, got {fixture_side!r}"
            )
        return None if fixture_side == "none" else "auto"
    if fixture_side is None:
        return None
    return _unit_directions(fixture_side, "fixture_side")[0]


def view_clusters(normals: np.ndarray, areas: np.ndarray) -> list[tuple[np.ndarray, float]]:
    """Faces grouped by the direction they look (area-weighted, largest first): from the
    densest direction (most area within 10 deg) every face within ``VIEW_CLUSTER_DEG``,
    repeated on the rest. Returns (area-weighted mean normal snapped to a cell axis within
    ``SNAP_DEG``, area) per cluster, down to 2 % of the area or 12 clusters."""
    key = np.round(np.asarray(normals) * 10.0).astype(np.int64)
    _, owner = np.unique(key, axis=0, return_inverse=True)
    owner = owner.ravel()
    area = np.bincount(owner, areas)
    mean = np.zeros((len(area), 3))
    np.add.at(mean, owner, normals * areas[:, None])
    direction = mean / np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-300)
    cosines = direction @ direction.T
    near = cosines >= np.cos(np.radians(10.0))
    free = area > 0
    total, out = float(area.sum()), []
    while free.any() and len(out) < 12 and area[free].sum() > 0.02 * total:
        density = near[:, free] @ area[free]
        seed = int(np.argmax(np.where(free, density, -1.0)))
        member = free & (cosines[seed] >= np.cos(np.radians(VIEW_CLUSTER_DEG)))
        view = mean[member].sum(axis=0)
        out.append((_snap(view / np.linalg.norm(view)), float(area[member].sum())))
        free &= ~member
    return out


def _snap(view: np.ndarray) -> np.ndarray:
    """``view`` turned onto the nearest cell axis when within ``SNAP_DEG`` of it."""
    k = int(np.argmax(np.abs(view)))
    axis = np.zeros(3)
    axis[k] = np.sign(view[k])
    return axis if view @ axis >= np.cos(np.radians(SNAP_DEG)) else view


def choose_spray_sides(
    mesh: trimesh.Trimesh,
    normals: np.ndarray,
    closed: bool,
    fixture,
    spray_radius_m: float = DEFAULT_SPOT_M / 2,
):
    """The views that see the part's large faces (see the module doc); returns (k, 3) unit
    directions and why, in words. ``fixture``: None, "auto" or a unit direction. A view of a
    solid must also see more than the spray spot's area: a smaller face is reached by the
    overspray of the view beside it, and passes of its own flood both."""
    clusters = view_clusters(normals, mesh.area_faces)
    down = np.array([0.0, 0.0, -1.0])
    total = float(mesh.area_faces.sum())
    if not closed:
        mean = (normals * mesh.area_faces[:, None]).sum(axis=0)
        view = _snap(mean / np.linalg.norm(mean)) if np.linalg.norm(mean) > 0.5 * total else None
        view = clusters[0][0] if view is None else view
        toward = down if isinstance(fixture, str) else fixture
        if toward is not None and view @ toward > 0:
            view = -view
        return view[None, :], "chosen: the open sheet's face" + _fixture_words(fixture, toward)
    sheet = (
        len(clusters) > 1
        and clusters[0][0] @ clusters[1][0] < -0.9
        and clusters[0][1] + clusters[1][1] >= THIN_SHEET_AREA * total
    )
    toward = (None if sheet else down) if isinstance(fixture, str) else fixture
    free = clusters
    if toward is not None:  # the faces looking at the fixture are its
        free = [c for c in clusters if c[0] @ toward < np.cos(np.radians(VIEW_CLUSTER_DEG))]
        free = free or clusters[:1]
    if sheet:
        keep = [c for c in clusters[:2] if any(c is f for f in free)] or clusters[:1]
        what = "a sheet's two faces"
        if len(keep) == 1:
            what = "the sheet's face the fixture leaves visible"
    else:
        least = max(LARGE_VIEW_FRACTION * free[0][1], np.pi * spray_radius_m**2)
        keep = free[:1] + [c for c in free[1:] if c[1] >= least]
        what = "the part's large faces"
    sides = np.array([c[0] for c in keep])
    return sides, f"chosen: {what}" + _fixture_words(fixture, toward)


def _fixture_words(fixture, toward) -> str:
    if toward is None:
        return "; no fixture" if fixture is None else "; fixture: auto, none for a sheet"
    where = side_label(toward)
    return f"; fixture: auto, on {where}" if isinstance(fixture, str) else f"; fixture on {where}"


def small_view_notes(mesh, normals, sides, max_angle_deg: float) -> list[str]:
    """One note per spray side that sees less than ``SMALL_VIEW_FRACTION`` of what the best
    single side would (faces within ``max_angle_deg`` of it), naming that side."""
    cos_max = np.cos(np.radians(max_angle_deg))
    areas = mesh.area_faces
    total = float(areas.sum())
    candidates = np.vstack([np.eye(3), -np.eye(3), [c[0] for c in view_clusters(normals, areas)]])
    seen = ((normals @ candidates.T) >= cos_max - 1e-12).T.astype(float) @ areas
    best = int(np.argmax(seen))
    notes = []
    for side in sides:
        area = float(areas[normals @ side >= cos_max - 1e-12].sum())
        if area < SMALL_VIEW_FRACTION * seen[best]:
            notes.append(
                f"spray side {side_label(side)} sees only {area:.4g} m^2 "
                f"({100 * area / total:.1f} % of the part's {total:.4g} m^2); "
                f"{side_label(candidates[best])} would see most "
                f"({seen[best]:.4g} m^2, {100 * seen[best] / total:.1f} %)"
            )
    return notes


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


def _read_mesh(path: str) -> tuple[trimesh.Trimesh, str | None, bool]:
    """The file's triangles, its units if it says, and whether it was Y-up (glTF)."""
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
    if os.path.splitext(path)[1].lower() in (".glb", ".gltf"):
        # trimesh keeps the file's axes; glTF is metres and Y-up by specification
        loaded = trimesh.Trimesh(
            trimesh.transform_points(loaded.vertices, GLTF_TO_Z_UP), loaded.faces, process=False
        )
        return loaded, "m", True
    return loaded, file_units, False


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
