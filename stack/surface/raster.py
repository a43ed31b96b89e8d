"""Raster strokes and gun poses on patches (reference §1 and §4).

Data types shared downstream (TTOI, kinematics, timing) live here because the
raster is where they are born. Units: metres, seconds, radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import networkx as nx
import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError, cKDTree

from stack.deposition.models import DepositionModel
from stack.errors import ConfigError, PlanningError
from stack.surface.options import RasterOptions
from stack.surface.segmentation import Patches


@dataclass(frozen=True)
class Stroke:
    """One straight-ish spray pass over a patch, sampled at a fixed step.

    ``points`` are gun (TCP) positions: surface point + standoff * normal.
    ``axes`` are unit spray directions (gun axis, pointing at the surface, = -n).
    ``valve_on`` is False in the lead-in / lead-out past the patch edge.
    """

    patch: int
    index: int
    points: np.ndarray  # (N, 3) m
    axes: np.ndarray  # (N, 3) unit
    surface_points: np.ndarray  # (N, 3) m
    valve_on: np.ndarray  # (N,) bool
    speed_m_s: np.ndarray  # (N,) commanded gun speed along the stroke (seam-adjusted)

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.points, axis=0), axis=1).sum())

    def reversed(self) -> Stroke:
        return Stroke(
            self.patch,
            self.index,
            self.points[::-1].copy(),
            self.axes[::-1].copy(),
            self.surface_points[::-1].copy(),
            self.valve_on[::-1].copy(),
            self.speed_m_s[::-1].copy(),
        )


@dataclass(frozen=True)
class GunPath:
    """The whole gun program as one pose sequence: strokes in tour order joined by air moves.

    ``stroke_id[i]`` is the index into ``strokes`` of the stroke pose i belongs to,
    or -1 for air-move (transition) poses. ``valve_on`` is only ever True on stroke poses.
    """

    points: np.ndarray  # (N, 3) m
    axes: np.ndarray  # (N, 3) unit spray directions
    stroke_id: np.ndarray  # (N,) int
    valve_on: np.ndarray  # (N,) bool
    speed_m_s: np.ndarray  # (N,) target gun speed on stroke poses, nan on air moves
    strokes: list[Stroke] = field(default_factory=list)


@dataclass(frozen=True)
class PatchRaster:
    """The strokes of one patch and how they were laid."""

    patch: int
    strokes: list[Stroke]
    direction: np.ndarray  # (3,) stroke direction (tangent at the patch centroid)
    cross: np.ndarray  # (3,) direction strokes step in
    spacing_m: float  # measured on the surface
    width_m: float  # surface width across the strokes
    seam_sides: tuple[str, str]  # (low, high) side across the strokes: free / owned / foreign


def _unit_rows(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _tangent_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(normal, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(normal, e1)


def _chain(segments: np.ndarray, tol: float) -> list[np.ndarray]:
    """Chain plane-section segments (M, 2, 3) into polylines (open chains or loops)."""
    if len(segments) == 0:
        return []
    ends = segments.reshape(-1, 3)
    _, flat = np.unique(np.round(ends / tol).astype(np.int64), axis=0, return_inverse=True)
    flat = flat.ravel()
    position = np.zeros((flat.max() + 1, 3))
    position[flat] = ends
    node = flat.reshape(-1, 2)
    node = node[node[:, 0] != node[:, 1]]
    graph = nx.Graph()
    graph.add_edges_from(node.tolist())
    chains = []
    for component in nx.connected_components(graph):
        sub = graph.subgraph(component)
        tips = [v for v, deg in sub.degree() if deg == 1]
        start = tips[0] if tips else next(iter(component))
        order = list(nx.dfs_preorder_nodes(sub, start))
        if not tips:
            order.append(order[0])
        chains.append(position[order])
    return [c for c in chains if len(c) >= 2]


def _resample(points: np.ndarray, step: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    points = points[keep]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    n = max(int(np.ceil(s[-1] / step)), 1) + 1
    t = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(t, s, points[:, k]) for k in range(3)])


def _convex_seams(patches: Patches, index: int) -> dict[int, bool]:
    """For each neighbour of patch ``index``: is the crease between them convex (ridge)?"""
    mesh = patches.workpiece.mesh
    fp = patches.face_patch
    pairs = mesh.face_adjacency
    a, b = fp[pairs[:, 0]], fp[pairs[:, 1]]
    mine = (a == index) ^ (b == index)
    other = np.where(a == index, b, a)
    keep = mine & (other >= 0)
    convex = mesh.face_adjacency_convex[keep]
    out = {}
    for nb in np.unique(other[keep]):
        out[int(nb)] = bool(convex[other[keep] == nb].mean() > 0.5)
    return out


#: boundary neighbour code of a wall (an unpainted face rising from the patch)
WALL = -2


class _PatchSurface:
    """A patch's mesh with normal interpolation and boundary classification."""

    def __init__(self, patches: Patches, index: int):
        self.sub = patches.submesh(index, local_normals=True, core=True)
        self.normals = np.asarray(self.sub.vertex_normals)
        vid = self.sub.metadata["vertex_index"]
        edges = self.sub.edges_sorted
        boundary_rows = trimesh.grouping.group_rows(edges, require_count=1)
        boundary = np.unique(edges[boundary_rows])
        neighbour = np.full(len(patches.workpiece.mesh.vertices), -1)
        neighbour[patches.wall_vertices(index)] = WALL
        for seam in patches.seams:
            if index in seam.patches:
                other = seam.patches[1] if seam.patches[0] == index else seam.patches[0]
                neighbour[np.unique(seam.edges)] = other
        self.index = index
        self.convex_seam = _convex_seams(patches, index)
        self.boundary_points = self.sub.vertices[boundary]
        self.boundary_neighbour = neighbour[vid[boundary]]
        self.boundary_is_seam = self.boundary_neighbour >= 0
        self.boundary_tree = cKDTree(self.boundary_points) if len(boundary) else None
        self.edge_length = float(self.sub.edges_unique_length.mean())
        self.blended_normals = patches.workpiece.vertex_normals[vid]

    def side_kind(self, points: np.ndarray) -> str:
        """'free' edge, seam 'owned' (we paint the stroke on it) or 'foreign' (they do).

        Convex seams (ridges) are painted like free edges from both sides: the far face turns
        away from this patch's gun, so the overspray past the ridge adds little there, while
        a single stroke on the ridge would starve it. Concave seams (valleys) would be flooded
        that way and get the shared seam stroke instead.
        """
        if self.boundary_tree is None or len(points) == 0:
            return "free"
        _, nearest = self.boundary_tree.query(points)
        nb = self.boundary_neighbour[np.atleast_1d(nearest)]
        if (nb == WALL).mean() > 0.5:
            return "owned"  # a stroke along the wall's foot: from beside it the wall shadows
        if (nb >= 0).mean() <= 0.5:
            return "free"
        other = int(np.bincount(nb[nb >= 0]).argmax())
        if self.convex_seam.get(other, False):
            return "free"  # a ridge: overspray past it lands on the far face at a grazing angle
        return "owned" if other > self.index else "foreign"

    def normals_at(self, points: np.ndarray, blended: bool = False) -> np.ndarray:
        """Interpolated vertex normals; ``blended`` uses the workpiece's normals, which at a
        seam average both patches (the gun then bisects the crease)."""
        closest, _, tri = trimesh.proximity.closest_point(self.sub, points)
        bary = trimesh.triangles.points_to_barycentric(self.sub.triangles[tri], closest)
        source = self.blended_normals if blended else self.normals
        return _unit_rows(np.einsum("ij,ijk->ik", bary, source[self.sub.faces[tri]]))

    def is_seam(self, points: np.ndarray) -> np.ndarray:
        """Whether each point (on the patch boundary) lies on a seam with another patch."""
        if self.boundary_tree is None or not self.boundary_is_seam.any():
            return np.zeros(len(points), bool)
        _, nearest = self.boundary_tree.query(points, k=min(3, len(self.boundary_points)))
        return self.boundary_is_seam[np.atleast_2d(nearest)].mean(axis=1) > 0.5


def _stroke_direction(patch, vertices: np.ndarray, options: RasterOptions) -> np.ndarray:
    e1, e2 = _tangent_basis(patch.normal)
    if options.direction is not None:
        d = np.asarray(options.direction, float)
        d = d - (d @ patch.normal) * patch.normal
        if np.linalg.norm(d) < 1e-6:
            raise ConfigError(
                f"patch {patch.index}: raster direction {options.direction} is along the "
                "patch normal"
            )
        return d / np.linalg.norm(d)
    local = (vertices - patch.centroid) @ np.column_stack([e1, e2])
    try:  # widths are those of the convex hull: a few points instead of every vertex
        local = local[ConvexHull(local).vertices]
    except (QhullError, ValueError):  # degenerate (collinear) patch: keep every point
        pass
    angles = np.radians(np.arange(0.0, 180.0, options.angle_step_deg))
    cross = np.column_stack([-np.sin(angles), np.cos(angles)])
    widths = np.ptp(local @ cross.T, axis=0)
    best = angles[int(np.argmin(widths))]
    return np.cos(best) * e1 + np.sin(best) * e2


def _surface_arc(surface: _PatchSurface, patch, direction, cross) -> tuple[np.ndarray, np.ndarray]:
    """Map plane offset o (along ``cross``) to arc length σ on the surface (central section).

    Spacing strokes equally in σ, not in o, keeps the film even on curved patches.
    """
    segments = trimesh.intersections.mesh_plane(surface.sub, direction, patch.centroid)
    pieces = _chain(segments, 1e-7)
    if not pieces:
        o = (surface.sub.vertices - patch.centroid) @ cross
        return np.array([o.min(), o.max()]), np.array([o.min(), o.max()])
    piece = max(pieces, key=lambda p: np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
    piece = _resample(piece, surface.edge_length / 4)
    o = (piece - patch.centroid) @ cross
    order = np.argsort(o)
    o, piece = o[order], piece[order]
    sigma = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(piece, axis=0), axis=1))])
    sigma -= np.interp(0.0, o, sigma) if o[0] <= 0 <= o[-1] else sigma[0]
    return o, sigma


def _extend(o: np.ndarray, sigma: np.ndarray, value: np.ndarray, forward: bool) -> np.ndarray:
    """σ(o) (forward) or o(σ) (inverse), continued with slope 1 outside the section."""
    xs, ys = (o, sigma) if forward else (sigma, o)
    out = np.interp(value, xs, ys)
    out = np.where(value < xs[0], ys[0] - (xs[0] - value), out)
    return np.where(value > xs[-1], ys[-1] + (value - xs[-1]), out)


def _cross_positions(sigma_lo: float, sigma_hi: float, spacing: float, sides) -> np.ndarray:
    """Stroke positions σ_k across the patch.

    A free edge lies between the outermost stroke and its neighbour (the outermost stroke runs
    up to s outside the part), so the edge gets full film. A seam is painted by one stroke on
    the seam itself, laid by the patch with the lower index ('owned'); the other patch
    ('foreign') starts one spacing inside, so the period carries on across the seam.
    """
    start = {"owned": sigma_lo, "foreign": sigma_lo + spacing}.get(sides[0])
    end = {"owned": sigma_hi, "foreign": sigma_hi - spacing}.get(sides[1])
    if start is not None and end is not None:
        if end < start + 0.5 * spacing:
            return np.array([(start + end) / 2])
        n = int(np.ceil((end - start) / spacing - 1e-6)) + 1
        return np.linspace(start, end, n)
    if start is not None:
        n = max(int(np.ceil((sigma_hi - start) / spacing - 1e-9)) + 1, 1)
        return start + np.arange(n) * spacing
    if end is not None:
        n = max(int(np.ceil((end - sigma_lo) / spacing - 1e-9)) + 1, 1)
        return end - np.arange(n)[::-1] * spacing
    width = sigma_hi - sigma_lo
    n = int(np.ceil(width / spacing)) + 1
    return (sigma_lo + sigma_hi) / 2 + (np.arange(n) - (n - 1) / 2) * spacing


def raster_patch(
    patches: Patches,
    index: int,
    spacing_m: float,
    speed_m_s: float,
    model: DepositionModel,
    options: RasterOptions | None = None,
) -> PatchRaster:
    """Parallel strokes over patch ``index``, spaced ``spacing_m`` on the surface.

    Strokes are plane sections of the patch (planes containing the stroke direction and the
    patch normal), resampled at ``options.step_m``, oriented along +direction, extended past
    the patch edge (valve open for the free-edge overspray, shut for the lead), and offset by
    the standoff along the interpolated vertex normals. Strokes needed outside the patch to
    cover a free edge copy their neighbour, shifted across.
    """
    options = options or RasterOptions()
    if not (np.isfinite(spacing_m) and spacing_m > 0):
        raise ConfigError(f"stroke spacing must be > 0, got {spacing_m}")
    if not (np.isfinite(speed_m_s) and speed_m_s > 0):
        raise ConfigError(f"gun speed must be > 0, got {speed_m_s}")
    patch = patches[index]
    if patches.whole_part:
        return _whole_part_raster(patches, index, spacing_m, speed_m_s, model, options)
    surface = _PatchSurface(patches, index)
    vertices = surface.sub.vertices
    direction = _stroke_direction(patch, vertices, options)
    cross = np.cross(patch.normal, direction)
    o_section, sigma_section = _surface_arc(surface, patch, direction, cross)
    o_vertices = (vertices - patch.centroid) @ cross
    lo, hi = o_vertices.min(), o_vertices.max()
    sigma_lo, sigma_hi = _extend(o_section, sigma_section, np.array([lo, hi]), True)
    overspray = model.extent_m[1] if options.edge_overspray_m is None else options.edge_overspray_m
    _check_pose_count(
        index, vertices, direction, float(sigma_hi - sigma_lo), spacing_m, overspray, options
    )
    band = 0.3 * spacing_m
    seam_sides = tuple(
        surface.side_kind(vertices[side])
        for side in (o_vertices <= lo + band, o_vertices >= hi - band)
    )
    sigma_k = _cross_positions(float(sigma_lo), float(sigma_hi), spacing_m, seam_sides)
    # Strokes squeezed to fit between two seams are faster, so the film stays at target.
    if len(sigma_k) > 1 and "free" not in seam_sides:
        speed_m_s = speed_m_s * spacing_m / float(np.diff(sigma_k).mean())
    o_k = _extend(o_section, sigma_section, sigma_k, False)
    # A stroke on an owned seam is cut just inside the patch and bisects the crease.
    inset = 0.05 * surface.edge_length
    on_seam = np.zeros(len(o_k), bool)
    if seam_sides[0] == "owned":
        on_seam |= np.isclose(sigma_k, sigma_lo)
        o_k = np.where(np.isclose(sigma_k, sigma_lo), lo + inset, o_k)
    if seam_sides[1] == "owned":
        on_seam |= np.isclose(sigma_k, sigma_hi)
        o_k = np.where(np.isclose(sigma_k, sigma_hi), hi - inset, o_k)

    bridge = 2.0 * model.extent_m[1] if options.hole_bridge_m is None else options.hole_bridge_m
    paths: list[tuple[np.ndarray | None, float, bool]] = []
    for o, sig, seam_stroke in zip(o_k, sigma_k, on_seam, strict=True):
        segments = trimesh.intersections.mesh_plane(surface.sub, cross, patch.centroid + o * cross)
        pieces = _bridge_gaps(_chain(segments, 1e-7), direction, bridge)
        pieces = [p for p in pieces if _length(p) >= options.min_stroke_m]
        if not pieces:
            paths.append((None, sig, False))
        for piece in pieces:
            paths.append((_resample(piece, options.step_m), sig, bool(seam_stroke)))

    guides = [(pts, sig) for pts, sig, _ in paths if pts is not None]
    if not guides:
        # Narrower than one spacing: every stroke runs outside; copy them from the mid-section.
        segments = trimesh.intersections.mesh_plane(surface.sub, cross, patch.centroid)
        pieces = _chain(segments, 1e-7)
        if not pieces:
            raise PlanningError(f"patch {index}: no stroke could be laid across it")
        piece = max(pieces, key=_length)
        if (piece[-1] - piece[0]) @ direction < 0:
            piece = piece[::-1]
        sigma_mid = float(_extend(o_section, sigma_section, np.array([0.0]), True)[0])
        guides = [(_resample(piece, options.step_m), sigma_mid)]
    # How far the part reaches along the stroke direction within one footprint radius across
    # each stroke: the valve stays open one spray radius past that real edge, not past where
    # the stroke's own plane section leaves a curved edge.
    along_v = (vertices - patch.centroid) @ direction
    reach_across = model.extent_m[0]
    spans: dict[float, list[tuple[float, float]]] = {}
    for pts, sig, _ in paths:
        if pts is not None:
            a, b = (pts[[0, -1]] - patch.centroid) @ direction
            spans.setdefault(sig, []).append((float(a), float(b)))
    strokes: list[Stroke] = []
    for k, (surface_pts, sig, seam_stroke) in enumerate(paths):
        if surface_pts is None:
            base, base_sig = min(guides, key=lambda g: abs(g[1] - sig))
            base_normals = surface.normals_at(base)
            shift = _unit_rows(cross - (base_normals @ cross)[:, None] * base_normals)
            surface_pts = base + (sig - base_sig) * shift
            normals = base_normals
            end_seam = (False, False)
        else:
            normals = surface.normals_at(surface_pts, blended=seam_stroke)
            end_seam = tuple(surface.is_seam(surface_pts[[0, -1]]).tolist())
        ends = (surface_pts[[0, -1]] - patch.centroid) @ direction
        o_here = float(np.median((surface_pts - patch.centroid) @ cross))
        shortfall = _edge_shortfall(
            ends,
            spans.get(sig, []),
            along_v[np.abs(o_vertices - o_here) <= reach_across],
            2.0 * reach_across,
            overspray,
        )
        strokes.append(
            _finish_stroke(
                index, k, surface_pts, normals, end_seam, overspray, speed_m_s, options, shortfall
            )
        )
    return PatchRaster(
        index,
        strokes,
        direction,
        cross,
        spacing_m,
        float(sigma_hi - sigma_lo),
        seam_sides,
    )


def _bridge_gaps(pieces: list[np.ndarray], direction: np.ndarray, bridge_m: float):
    """Pieces of one plane section, oriented along ``direction`` and in order; a gap (a hole,
    a notch) narrower than ``bridge_m`` is crossed with the valve open: its two pieces become
    one stroke. Across a wider gap each piece keeps its own edge overspray and lead."""
    oriented = [p[::-1] if (p[-1] - p[0]) @ direction < 0 else p for p in pieces]
    oriented.sort(key=lambda p: float(p[0] @ direction))
    out: list[np.ndarray] = []
    for piece in oriented:
        if out:
            end = float(out[-1][-1] @ direction)
            rest = piece[piece @ direction > end]  # overlapping branches of a broken section
            if len(rest) == 0:
                continue
            if np.linalg.norm(rest[0] - out[-1][-1]) < bridge_m or len(rest) < len(piece):
                out[-1] = np.vstack([out[-1], rest])
                continue
        out.append(piece)
    return out


def _edge_shortfall(ends, spans, along_near, limit, overspray) -> tuple[float, float]:
    """How far past each end of a stroke the part still reaches within one footprint radius
    across it (a curved edge), up to ``limit``; never so far that the valve stays open into
    the next piece of the same section (across a hole), which paints its own edge."""
    a, b = float(ends[0]), float(ends[1])
    nxt = min((s for s, _ in spans if s > b + 1e-9), default=np.inf)
    prv = max((e for _, e in spans if e < a - 1e-9), default=-np.inf)
    fwd = along_near[(along_near > b) & (along_near < min(nxt, b + limit))]
    bwd = along_near[(along_near < a) & (along_near > max(prv, a - limit))]
    out = [float(a - bwd.min()) if len(bwd) else 0.0, float(fwd.max() - b) if len(fwd) else 0.0]
    if np.isfinite(prv):
        out[0] = min(out[0], max(0.0, a - prv - overspray))
    if np.isfinite(nxt):
        out[1] = min(out[1], max(0.0, nxt - b - overspray))
    return out[0], out[1]


def _whole_part_raster(
    patches: Patches,
    index: int,
    spacing_m: float,
    speed_m_s: float,
    model: DepositionModel,
    options: RasterOptions,
) -> PatchRaster:
    """Straight passes over one view of a small part, from a plane one standoff above its
    highest face, overspray included (the spray spot is larger than the part's faces).

    Film per pass scales as h₀/h with the gun distance h, so faces below the top get less:
    the speed is scaled by the area-weighted mean of h₀/h to centre the film on target.
    """
    patch = patches[index]
    mesh = patches.workpiece.mesh
    faces = patch.faces
    view = patch.normal
    vertices = mesh.vertices[np.unique(mesh.faces[faces])]
    direction = _stroke_direction(patch, vertices, options)
    cross = np.cross(view, direction)
    rel = vertices - patch.centroid
    o_v, along_v, up_v = rel @ cross, rel @ direction, rel @ view
    top = float(up_v.max())
    depth = top - (mesh.triangles_center[faces] - patch.centroid) @ view
    weights = mesh.area_faces[faces]
    scale = float(weights @ (options.standoff_m / (options.standoff_m + depth)) / weights.sum())
    width = float(np.ptp(o_v))
    _check_pose_count(index, vertices, direction, width, spacing_m, model.extent_m[1], options)
    # put a pass straight over the recessed faces (pocket floors, steps): walls shadow the
    # oblique rays from passes beside them
    centres = (mesh.triangles_center[faces] - patch.centroid) @ cross
    recessed = depth > 0.02 * options.standoff_m
    phase = (
        float(np.average(centres[recessed], weights=weights[recessed]))
        if recessed.any()
        else (0.5 * float(o_v.min() + o_v.max()))
    )
    k_lo = int(np.floor((o_v.min() - phase) / spacing_m + 1e-9))
    k_hi = int(np.ceil((o_v.max() - phase) / spacing_m - 1e-9))
    o_k = phase + spacing_m * np.arange(k_lo, k_hi + 1)
    reach = model.extent_m[0]
    overspray = model.extent_m[1] if options.edge_overspray_m is None else options.edge_overspray_m
    strokes = []
    for o in o_k:
        near = np.abs(o_v - o) <= reach
        if not near.any():
            continue
        a, b = float(along_v[near].min()), float(along_v[near].max())
        n = max(int(np.ceil((b - a) / options.step_m)), 1) + 1
        line = np.linspace(a, b, n)
        surface_pts = patch.centroid + o * cross + line[:, None] * direction + top * view
        normals = np.tile(view, (n, 1))
        strokes.append(
            _finish_stroke(
                index,
                len(strokes),
                surface_pts,
                normals,
                (False, False),
                overspray,
                speed_m_s * scale,
                options,
            )
        )
    if not strokes:
        raise PlanningError(f"patch {index}: no pass could be laid across it")
    return PatchRaster(index, strokes, direction, cross, spacing_m, width, ("free", "free"))


def _check_pose_count(
    index: int,
    vertices: np.ndarray,
    direction: np.ndarray,
    width_m: float,
    spacing_m: float,
    overspray_m: float,
    options: RasterOptions,
) -> None:
    """Refuse, before anything is allocated, a raster with more than ``max_poses`` poses.

    Estimate: strokes across the surface width, each as long as the patch along the stroke
    direction plus overspray and lead at both ends, sampled at the step.
    """
    strokes = width_m / spacing_m + 2.0
    along = float(np.ptp(vertices @ direction)) + 2.0 * (overspray_m + options.lead_m)
    poses = strokes * (along / options.step_m + 1.0)
    if poses > options.max_poses:
        raise ConfigError(
            f"patch {index}: about {poses:.3g} gun poses ({strokes:.0f} strokes "
            f"{spacing_m * 1e3:.4g} mm apart, {along:.3g} m long including lead, at a "
            f"{options.step_m * 1e3:g} mm step) exceed the limit of {options.max_poses:,} "
            "(raster.max_poses); check raster.step_mm and raster.lead_mm, the spray "
            "radius (it sets the spacing) and the part's units"
        )


def _length(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def _finish_stroke(
    patch: int,
    index: int,
    surface_pts: np.ndarray,
    normals: np.ndarray,
    end_seam: tuple[bool, bool],
    overspray: float,
    speed: float,
    options: RasterOptions,
    shortfall: tuple[float, float] = (0.0, 0.0),
) -> Stroke:
    """Add overspray (valve open) and lead (valve shut) straight on past both ends.

    ``shortfall``: how much further (along the stroke direction) the part reaches near this
    stroke than its ends; the valve stays open that much longer at a free end."""
    step = options.step_m
    parts_pts, parts_n, parts_on = [], [], []
    for end in (0, 1):
        extra = 0.0 if end_seam[end] else overspray + shortfall[end]
        total = extra + options.lead_m
        n = int(np.ceil(total / step - 1e-9))
        if n == 0:
            parts_pts.append(np.zeros((0, 3)))
            parts_n.append(np.zeros((0, 3)))
            parts_on.append(np.zeros(0, bool))
            continue
        if end == 0:
            tip, inner, normal = (
                surface_pts[0],
                surface_pts[min(1, len(surface_pts) - 1)],
                normals[0],
            )
        else:
            tip, inner, normal = (
                surface_pts[-1],
                surface_pts[max(-2, -len(surface_pts))],
                normals[-1],
            )
        tangent = tip - inner
        tangent = tangent - (tangent @ normal) * normal
        tangent /= np.linalg.norm(tangent)
        dist = np.linspace(total / n, total, n)
        pts = tip + dist[:, None] * tangent
        on = dist <= extra + 1e-9
        if end == 0:
            pts, on = pts[::-1], on[::-1]
        parts_pts.append(pts)
        parts_n.append(np.tile(normal, (n, 1)))
        parts_on.append(on)
    surf = np.vstack([parts_pts[0], surface_pts, parts_pts[1]])
    nrm = np.vstack([parts_n[0], normals, parts_n[1]])
    on = np.concatenate([parts_on[0], np.ones(len(surface_pts), bool), parts_on[1]])
    return Stroke(
        patch=patch,
        index=index,
        points=surf + options.standoff_m * nrm,
        axes=-nrm,
        surface_points=surf,
        valve_on=on,
        speed_m_s=np.full(len(surf), speed),
    )


def shut_valve_where_blocked(
    strokes: list[Stroke], mesh: trimesh.Trimesh, standoff_m: float
) -> tuple[list[Stroke], int]:
    """Shut the valve where the gun's own aim ray meets the part well before the standoff:
    the gun is inside or just above another body of the workpiece (a stroke of the base plate
    running through a tank standing on it), where it would flood that body at point-blank
    range and could not paint its aim point anyway. Returns (strokes, poses shut)."""
    guns = np.vstack([s.points for s in strokes])
    axes = np.vstack([s.axes for s in strokes])
    valve = np.concatenate([s.valve_on for s in strokes])
    idx = np.flatnonzero(valve)
    blocked = np.zeros(len(guns), bool)
    if len(idx):
        locations, ray, _ = mesh.ray.intersects_location(guns[idx], axes[idx], multiple_hits=False)
        if len(ray):
            dist = np.einsum("ij,ij->i", locations - guns[idx][ray], axes[idx][ray])
            blocked[idx[ray[dist < 0.8 * standoff_m]]] = True
    if not blocked.any():
        return strokes, 0
    out, start = [], 0
    for s in strokes:
        stop = start + len(s.points)
        out.append(replace(s, valve_on=s.valve_on & ~blocked[start:stop]))
        start = stop
    return out, int(blocked.sum())


def program_from_strokes(strokes: list[Stroke]):
    """The gun following ``strokes`` ideally at their speeds, valve shut between strokes."""
    from stack.surface.coating import SprayProgram

    if not strokes:
        raise PlanningError("no strokes to spray")
    positions = np.vstack([s.points for s in strokes])
    axes = np.vstack([s.axes for s in strokes])
    speeds = np.concatenate([s.speed_m_s for s in strokes])
    valve = np.concatenate([s.valve_on for s in strokes])
    valve[np.cumsum([len(s.points) for s in strokes]) - 1] = False  # no paint on the jump
    return SprayProgram.from_speeds(positions, axes, speeds, valve)


#: Film under a pose is averaged with weights rate**p: p = 1 is the whole footprint, larger p
#: looks closer under the gun, which a narrow starved crease needs.
SEAM_KERNEL_POWER = 1.0


@dataclass(frozen=True)
class SeamTuning:
    """What seam-speed tuning did: film in the seam band before and after (µm)."""

    zone_samples: int
    band_points: int
    iterations: int
    band_before: tuple[float, float, float]  # min, mean, max
    band_after: tuple[float, float, float]
    speed_range: tuple[float, float]  # slowest, fastest commanded in the band (m/s)


def tune_seam_speeds(
    strokes: list[Stroke],
    patches: Patches,
    model: DepositionModel,
    target_um: float,
    iterations: int = 4,
    speed_limits: tuple[float, float] = (0.4, 2.5),
    points: np.ndarray | None = None,
    normals: np.ndarray | None = None,
    scope: str = "seams",
) -> tuple[list[Stroke], SeamTuning | None]:
    """Re-time strokes near patch seams and walls so they are neither starved nor flooded (§1).

    Rasters of two patches overlap or leave a gap where they meet, the more so across a crease.
    Film scales as 1/v, so for every stroke pose within (footprint radius + one spacing) of a
    seam we set v ← v · q̄/q_d, q̄ being the predicted film under that pose's footprint
    (weighted by the deposition rate), and repeat a few times. Speeds stay within
    ``speed_limits`` × the patch speed and are smoothed along each stroke; poses away from the
    seams keep the optimised speed.
    """
    from stack.surface.coating import FilmPairs, deposition_pairs

    if scope not in ("seams", "all"):
        raise ConfigError(f"seam tuning scope must be 'seams' or 'all', got {scope!r}")
    walls = np.zeros(0, np.int64) if patches.whole_part else patches.wall_vertices()
    if not patches.seams and not len(walls) and scope == "seams":
        return strokes, None
    mesh = patches.workpiece.mesh
    if points is None:
        painted = np.unique(mesh.faces[patches.face_patch >= 0])
        points, normals = mesh.vertices[painted], patches.workpiece.vertex_normals[painted]
    if patches.seams or len(walls):
        seam_vertices = np.unique(
            np.concatenate([walls, *[s.edges.ravel() for s in patches.seams]])
        ).astype(np.int64)
        seam_tree = cKDTree(mesh.vertices[seam_vertices])
    else:
        seam_tree = None
    reach = max(model.extent_m)
    spacing = np.median(
        [
            np.linalg.norm(a.surface_points.mean(0) - b.surface_points.mean(0))
            for a, b in zip(strokes[:-1], strokes[1:], strict=True)
            if a.patch == b.patch
        ]
        or [reach]
    )
    zone = reach + spacing
    sizes = [len(s.points) for s in strokes]
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    surf = np.vstack([s.surface_points for s in strokes])
    guns = np.vstack([s.points for s in strokes])
    axes = np.vstack([s.axes for s in strokes])
    along = np.vstack([np.gradient(s.points, axis=0) for s in strokes])
    base = np.concatenate([s.speed_m_s for s in strokes])
    valve = np.concatenate([s.valve_on for s in strokes])
    if scope == "all":
        near_seam = valve.copy()
    else:
        near_seam = (seam_tree.query(surf)[0] <= zone) & valve
    zone_idx = np.flatnonzero(near_seam)
    if len(zone_idx) == 0:
        return strokes, None
    if scope == "all" or seam_tree is None:
        band_points = np.ones(len(points), bool)
    else:
        band_points = seam_tree.query(points)[0] <= reach
    weight_i, weight_j, weight = [], [], []
    for i, j, rate in deposition_pairs(
        model, guns[zone_idx], axes[zone_idx], along[zone_idx], points, normals, mesh
    ):
        weight_i.append(i)
        weight_j.append(j)
        weight.append(rate**SEAM_KERNEL_POWER)
    wi, wj, w = (np.concatenate(x) for x in (weight_i, weight_j, weight))
    norm = np.bincount(wj, weights=w, minlength=len(zone_idx))
    speed = base.copy()
    before = None
    current = strokes
    pairs = FilmPairs.of(model, program_from_strokes(strokes), points, normals, mesh)
    for _ in range(iterations + 1):
        film = pairs.film_um(program_from_strokes(current))
        band = film[band_points]
        stats = (float(band.min()), float(band.mean()), float(band.max()))
        before = before or stats
        if _ == iterations:
            break
        local = np.bincount(wj, weights=w * film[wi], minlength=len(zone_idx))
        ratio = np.where(norm > 0, local / np.maximum(norm, 1e-12), target_um) / target_um
        new = speed[zone_idx] * ratio
        lo, hi = speed_limits
        speed[zone_idx] = np.clip(new, lo * base[zone_idx], hi * base[zone_idx])
        speed = _smooth_along_strokes(speed, offsets, near_seam)
        current = [
            replace(s, speed_m_s=speed[offsets[k] : offsets[k + 1]].copy())
            for k, s in enumerate(strokes)
        ]
    tuning = SeamTuning(
        zone_samples=int(len(zone_idx)),
        band_points=int(band_points.sum()),
        iterations=iterations,
        band_before=before,
        band_after=stats,
        speed_range=(float(speed[zone_idx].min()), float(speed[zone_idx].max())),
    )
    return current, tuning


def _smooth_along_strokes(speed: np.ndarray, offsets: np.ndarray, mask: np.ndarray, width=5):
    """Moving average of log speed along each stroke, applied where ``mask`` is set."""
    out = speed.copy()
    kernel = np.ones(width) / width
    for a, b in zip(offsets[:-1], offsets[1:], strict=True):
        if not mask[a:b].any() or b - a < width:
            continue
        padded = np.pad(np.log(speed[a:b]), width // 2, mode="edge")
        smooth = np.exp(np.convolve(padded, kernel, mode="valid"))
        out[a:b] = np.where(mask[a:b], smooth, speed[a:b])
    return out
