"""Patches: split a workpiece's paintable surface into pieces a raster can paint (reference §1).

Algorithm (all on the paintable faces):

1. Smooth regions: connected components of the face graph after cutting sharp edges
   (dihedral angle > ``sharp_edge_deg``) and the edges between faces of different spray
   sides (each face belongs to the side it faces most: no patch spans two views).
2. A smooth region whose normals all lie within ``max_normal_deviation_deg`` of its
   area-weighted mean normal is one patch. Otherwise it is split by region growing: from a
   seed (the face closest to the remaining faces' mean normal) grow best-first across smooth
   edges, accepting a face while its normal stays within the deviation of the running
   area-weighted patch normal.
3. Slivers (area < ``min_patch_area_m2``) are merged, smallest first, into the adjacent patch
   with the most similar mean normal; a sliver with no painted neighbour (an island, e.g. a
   pocket floor between unpainted walls) is left unpainted and reported in ``notes``, unless
   its spray side has no big patch at all (a block's flank seen from the side): then that
   side's islands form one patch. When no patch reaches the minimum (a small part: every
   face smaller than the spray spot) the part is painted by whole-part passes: one patch per
   spray side ("view"), noted.
4. Overrides: ``labels`` (per-face patch ids, -1 = not painted) replace 1-3; ``target_count``
   merges the most similar adjacent pair (the pair whose union has the smallest worst-face
   deviation from its mean normal) until the count is reached; when there are too few
   patches it first re-grows with a tighter deviation.

Patches are numbered by decreasing area. Seams are the shared edges of adjacent patches.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import networkx as nx
import numpy as np
import scipy.sparse as sp
import trimesh
from scipy.sparse.csgraph import connected_components

from stack.errors import ConfigError
from stack.surface.options import SegmentationOptions
from stack.surface.workpiece import Workpiece, angle_weighted_vertex_normals, side_label


@dataclass(frozen=True)
class Patch:
    """One patch: its faces, area-weighted mean ``normal`` and ``centroid`` (m), the largest
    angle between a face normal and ``normal``, and the indices of adjacent patches."""

    index: int
    faces: np.ndarray  # (n,) int, ascending
    area_m2: float
    normal: np.ndarray  # (3,) unit
    centroid: np.ndarray  # (3,) m
    max_deviation_deg: float
    neighbours: tuple[int, ...]


@dataclass(frozen=True)
class Seam:
    """Boundary shared by patches ``patches = (a, b)``, a < b.

    ``edges`` are mesh vertex index pairs; ``polylines`` chain them into vertex index paths
    (closed loops repeat their first vertex); ``dihedral_deg`` is the mean dihedral angle
    across the seam, ``angle_deg`` the angle between the two patch normals.
    """

    patches: tuple[int, int]
    edges: np.ndarray  # (E, 2) int
    polylines: tuple[np.ndarray, ...]
    length_m: float
    dihedral_deg: float
    angle_deg: float


@dataclass(frozen=True)
class Patches:
    """Segmentation result. ``face_patch[f]`` is the patch of face f, -1 = not painted."""

    workpiece: Workpiece
    face_patch: np.ndarray  # (F,) int
    patches: tuple[Patch, ...]
    seams: tuple[Seam, ...]
    options: SegmentationOptions
    notes: tuple[str, ...] = ()
    #: every patch was smaller than the minimum: each patch is one view of the whole part
    #: (faces facing one spray side, possibly disconnected), painted by straight passes
    whole_part: bool = False

    def __len__(self) -> int:
        return len(self.patches)

    def __iter__(self):
        return iter(self.patches)

    def __getitem__(self, i: int) -> Patch:
        return self.patches[i]

    def seam(self, a: int, b: int) -> Seam | None:
        key = (min(a, b), max(a, b))
        return next((s for s in self.seams if s.patches == key), None)

    def core_faces(self, i: int) -> np.ndarray:
        """The faces of patch ``i`` within ``max_normal_deviation_deg`` of its normal: what its
        raster is laid on. Slivers merged into the patch across a sharp edge (a hole's wall, a
        narrow bevel) are painted by those strokes' overspray, not followed by them."""
        patch = self.patches[i]
        cos_max = np.cos(np.radians(self.options.max_normal_deviation_deg))
        core = patch.faces[self.workpiece.face_normals[patch.faces] @ patch.normal >= cos_max]
        if self.workpiece.mesh.area_faces[core].sum() < 0.5 * patch.area_m2:
            return patch.faces
        return core

    def wall_vertices(self, index: int | None = None) -> np.ndarray:
        """Vertices where a painted face (of patch ``index``, or any) meets an unpainted face
        rising from it (a concave edge sharper than 45 deg: a tray's or a pocket's wall).
        The wall shadows oblique spray, so the raster lays a stroke along its foot."""
        mesh = self.workpiece.mesh
        fp, normals = self.face_patch, self.workpiece.face_normals
        pairs = mesh.face_adjacency
        concave = ~mesh.face_adjacency_convex
        out = []
        for x, y in ((pairs[:, 0], pairs[:, 1]), (pairs[:, 1], pairs[:, 0])):
            mine = fp[x] >= 0 if index is None else fp[x] == index
            steep = np.einsum("ij,ij->i", normals[x], normals[y]) < np.cos(np.radians(45.0))
            out.append(mesh.face_adjacency_edges[mine & (fp[y] < 0) & concave & steep])
        return np.unique(np.concatenate(out).ravel())

    def submesh(self, i: int, local_normals: bool = True, core: bool = False) -> trimesh.Trimesh:
        """Patch ``i`` as its own mesh; ``metadata["vertex_index"]`` maps to workpiece vertices.

        With ``local_normals`` the vertex normals are re-weighted over this patch's faces only,
        so a seam vertex carries this patch's normal rather than a blend across the crease.
        ``core`` keeps only :meth:`core_faces`.
        """
        mesh = self.workpiece.mesh
        faces = mesh.faces[self.core_faces(i) if core else self.patches[i].faces]
        used, inverse = np.unique(faces, return_inverse=True)
        sub = trimesh.Trimesh(mesh.vertices[used], inverse.reshape(-1, 3), process=False)
        if local_normals:
            source = self.core_faces(i) if core else self.patches[i].faces
            normals = angle_weighted_vertex_normals(
                sub, face_normals=self.workpiece.face_normals[source]
            )
        else:
            normals = self.workpiece.vertex_normals[used]
        sub.vertex_normals = normals
        sub.metadata["vertex_index"] = used
        sub.metadata["patch"] = i
        return sub

    def summary(self) -> dict:
        return {
            "patches": len(self.patches),
            "areas_m2": [round(p.area_m2, 6) for p in self.patches],
            "normals": [np.round(p.normal, 4).tolist() for p in self.patches],
            "seams": [
                {"patches": list(s.patches), "length_m": round(s.length_m, 6)} for s in self.seams
            ],
            "notes": list(self.notes),
        }


def segment(
    workpiece: Workpiece,
    options: SegmentationOptions | None = None,
    labels=None,
    target_count: int | None = None,
) -> Patches:
    """Split ``workpiece``'s paintable faces into patches (see the module docstring).

    ``labels`` / ``target_count`` override the options' own; without options no narrow
    strips are merged (the planner passes ``segmentation:`` resolved by ``for_spray``)."""
    options = options or SegmentationOptions(min_patch_width_mm=None)
    labels = options.labels if labels is None else labels
    target_count = options.target_count if target_count is None else target_count
    mesh = workpiece.mesh
    n_faces = len(mesh.faces)
    notes: list[str] = []
    if labels is not None:
        if target_count is not None:
            raise ConfigError("give either labels or target_count, not both")
        face_patch = _check_labels(labels, n_faces)
        notes.append("patches from user labels")
    else:
        graph = _FaceGraph(workpiece)
        face_patch = _grow_and_merge(graph, options, notes)
        if face_patch.max() < 0:
            face_patch = _views(workpiece)
            notes.append(
                f"every patch is smaller than min_patch_area_m2 = {options.min_patch_area_m2:g}"
                f": painted by whole-part passes, one set per view ({face_patch.max() + 1})"
            )
            return _build(workpiece, face_patch, options, notes, whole_part=True)
        if options.min_patch_width_m and target_count is None:
            face_patch = _merge_narrow(graph, options, face_patch, notes)
        if target_count is not None:
            if int(target_count) != target_count or target_count < 1:
                raise ConfigError(f"target_count must be a positive integer, got {target_count}")
            face_patch = _reach_count(graph, options, face_patch, int(target_count), notes)
    return _build(workpiece, face_patch, options, notes)


# ----------------------------------------------------------------------------- internals


class _FaceGraph:
    """Adjacency of paintable faces, with dihedral angles and shared-edge lengths."""

    def __init__(self, wp: Workpiece):
        mesh = wp.mesh
        self.n = len(mesh.faces)
        self.paint = wp.paintable_faces
        self.normals = wp.face_normals
        self.areas = mesh.area_faces
        pairs = mesh.face_adjacency
        keep = self.paint[pairs[:, 0]] & self.paint[pairs[:, 1]]
        # each spray side gets its own patches: no patch spans two views
        self.sides = wp.spray_side
        self.side = np.argmax(wp.face_normals @ wp.spray_side.T, axis=1)
        keep &= self.side[pairs[:, 0]] == self.side[pairs[:, 1]]
        self.pairs = pairs[keep]
        n_a, n_b = wp.face_normals[self.pairs[:, 0]], wp.face_normals[self.pairs[:, 1]]
        self.angles = np.arccos(np.clip(np.einsum("ij,ij->i", n_a, n_b), -1.0, 1.0))
        edges = mesh.face_adjacency_edges[keep]
        self.edge_len = np.linalg.norm(
            mesh.vertices[edges[:, 0]] - mesh.vertices[edges[:, 1]], axis=1
        )
        self.perimeter = mesh.edges_unique_length[mesh.faces_unique_edges].sum(axis=1)

    def smooth_csr(self, sharp_deg: float) -> sp.csr_matrix:
        smooth = self.angles <= np.radians(sharp_deg)
        a, b = self.pairs[smooth].T
        data = np.ones(2 * len(a))
        return sp.csr_matrix((data, (np.r_[a, b], np.r_[b, a])), shape=(self.n, self.n))


def _check_labels(labels, n_faces: int) -> np.ndarray:
    arr = np.asarray(labels)
    if arr.shape != (n_faces,):
        raise ConfigError(f"labels: got {arr.size} entries, the mesh has {n_faces} faces")
    if not np.issubdtype(arr.dtype, np.integer):
        if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)):
            raise ConfigError("labels must be integers (-1 = not painted)")
        arr = arr.astype(np.int64)
    if arr.min() < -1:
        raise ConfigError(f"labels must be >= -1 (-1 = not painted), got {arr.min()}")
    out = np.full(n_faces, -1, np.int64)
    painted = arr >= 0
    if not painted.any():
        raise ConfigError("labels: no face is assigned to a patch")
    out[painted] = np.unique(arr[painted], return_inverse=True)[1]
    return out


def _grow_and_merge(g: _FaceGraph, opt: SegmentationOptions, notes=None) -> np.ndarray:
    csr = g.smooth_csr(opt.sharp_edge_deg)
    paint_idx = np.flatnonzero(g.paint)
    _, comp = connected_components(csr[paint_idx][:, paint_idx], directed=False)
    cos_max = np.cos(np.radians(opt.max_normal_deviation_deg))
    face_patch = np.full(g.n, -1, np.int64)
    order = np.argsort(comp, kind="stable")
    splits = np.flatnonzero(np.diff(comp[order])) + 1
    next_label = 0
    for region in np.split(paint_idx[order], splits):
        mean = _unit((g.normals[region] * g.areas[region, None]).sum(axis=0))
        if np.all(g.normals[region] @ mean >= cos_max - 1e-9):
            face_patch[region] = next_label
            next_label += 1
        else:
            next_label = _region_grow(g, csr, region, cos_max, face_patch, next_label)
    return _merge_slivers(g, face_patch, opt.min_patch_area_m2, notes)


def _region_grow(g, csr, region, cos_max, face_patch, next_label) -> int:
    """Best-first growth inside one smooth region; writes labels, returns the next label.

    Seeds sit in the dominant normal direction of what is left (the ~6 deg normal bin with
    the most area), so the big flat or gently curved part of a region becomes one patch and
    the steep rest is split off, independent of face order.
    """
    indptr, indices = csr.indptr, csr.indices.tolist()
    normals, areas = g.normals, g.areas
    free = np.zeros(g.n, bool)
    free[region] = True
    left = len(region)
    while left:
        rest = np.flatnonzero(free)
        bins, inv = np.unique(np.round(normals[rest] * 10), axis=0, return_inverse=True)
        inv = inv.ravel()
        best = np.argmax(np.bincount(inv, areas[rest], minlength=len(bins)))
        seed = int(rest[np.flatnonzero(inv == best)[0]])
        acc = normals[seed] * areas[seed]
        face_patch[seed] = next_label
        free[seed] = False
        left -= 1
        heap = [(0.0, j) for j in indices[indptr[seed] : indptr[seed + 1]] if free[j]]
        heapq.heapify(heap)
        while heap:
            _, f = heapq.heappop(heap)
            if not free[f]:
                continue
            n = _unit(acc)
            if normals[f] @ n < cos_max:
                continue  # may seed or join a later patch
            face_patch[f] = next_label
            free[f] = False
            left -= 1
            acc = acc + normals[f] * areas[f]
            n = _unit(acc)
            for j in indices[indptr[f] : indptr[f + 1]]:
                if free[j]:
                    heapq.heappush(heap, (-float(normals[j] @ n), j))
        # the running mean drifts while growing: hand back faces the final mean rejects
        for _ in range(5):
            members = np.flatnonzero(face_patch == next_label)
            n = _unit((normals[members] * areas[members, None]).sum(axis=0))
            out = members[(normals[members] @ n < cos_max - 1e-9) & (members != seed)]
            if not len(out):
                break
            face_patch[out] = -1
            free[out] = True
            left += len(out)
        next_label += 1
    return next_label


def _patch_stats(g: _FaceGraph, face_patch: np.ndarray):
    painted = face_patch >= 0
    k = int(face_patch.max()) + 1 if painted.any() else 0
    area = np.bincount(face_patch[painted], g.areas[painted], minlength=k)
    wn = g.normals[painted] * g.areas[painted, None]
    nsum = np.stack([np.bincount(face_patch[painted], wn[:, i], minlength=k) for i in range(3)], 1)
    return area, nsum


def _patch_pairs(g: _FaceGraph, face_patch: np.ndarray):
    """Adjacent patch pairs (a < b) and their shared-edge length."""
    la, lb = face_patch[g.pairs[:, 0]], face_patch[g.pairs[:, 1]]
    sel = (la != lb) & (la >= 0) & (lb >= 0)
    if not sel.any():
        return np.zeros((0, 2), np.int64), np.zeros(0)
    key = np.column_stack([np.minimum(la[sel], lb[sel]), np.maximum(la[sel], lb[sel])])
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    return uniq, np.bincount(inv.ravel(), g.edge_len[sel])


def _views(wp: Workpiece) -> np.ndarray:
    """Paintable faces grouped by the spray side they face most (one patch per view)."""
    side = np.argmax(wp.face_normals @ wp.spray_side.T, axis=1)
    return _compact(np.where(wp.paintable_faces, side, -1))


def _merge_slivers(g, face_patch, min_area, notes=None) -> np.ndarray:
    face_patch = _compact(face_patch)
    while True:
        area, nsum = _patch_stats(g, face_patch)
        pairs, seam_len = _patch_pairs(g, face_patch)
        small = [p for p in np.argsort(area) if area[p] < min_area]
        normal = nsum / np.maximum(np.linalg.norm(nsum, axis=1, keepdims=True), 1e-300)
        merged = False
        for p in small:
            touch = (pairs == p).any(axis=1)
            if not touch.any():
                continue  # an isolated island: keep it
            other = pairs[touch].sum(axis=1) - p
            score = normal[other] @ normal[p] + 1e-9 * seam_len[touch]
            face_patch[face_patch == p] = other[np.argmax(score)]
            merged = True
            break
        if not merged:
            islands = [p for p in small if not (pairs == p).any()]
            big = np.flatnonzero(area >= min_area)
            islands = _view_of_islands(g, face_patch, islands, big, notes)
            if islands and len(big) and notes is not None:
                notes.append(
                    f"{len(islands)} isolated sliver(s) below {min_area:g} m^2 left unpainted "
                    f"({area[islands].sum():.3g} m^2)"
                )
            if islands and len(big):
                face_patch[np.isin(face_patch, islands)] = -1
            elif islands:  # nothing big: the caller paints the whole part by views
                face_patch[:] = -1
            return _compact(face_patch)
        face_patch = _compact(face_patch)


def _view_of_islands(g, face_patch, islands, big, notes) -> list[int]:
    """Islands of a spray side that has no big patch become one patch for that side (a
    block's 35 mm high flank seen from the side): a view is never left out for being made of
    small faces. Returns the islands still isolated."""
    if not len(big):
        return islands
    patch_side = np.full(int(face_patch.max()) + 1, -1)
    painted = face_patch >= 0
    patch_side[face_patch[painted]] = g.side[painted]
    sides_with_big = set(patch_side[big].tolist())
    for side in sorted(set(patch_side[islands].tolist()) - sides_with_big):
        members = [p for p in islands if patch_side[p] == side]
        face_patch[np.isin(face_patch, members)] = members[0]
        if notes is not None:
            area = float(g.areas[face_patch == members[0]].sum())
            notes.append(
                f"spray side {side_label(g.sides[side])} has only faces below the minimum patch "
                f"area: painted as one patch ({area:.3g} m^2)"
            )
    return [p for p in islands if patch_side[p] in sides_with_big]


def _merge_narrow(g: _FaceGraph, opt: SegmentationOptions, face_patch, notes) -> np.ndarray:
    """Merge strips narrower than ``min_patch_width_m`` into a neighbour, narrowest first: the
    one sharing the longest seam, then the largest, whose union with the strip keeps every
    face within the normal deviation of the union's mean normal."""
    cos_max = np.cos(np.radians(opt.max_normal_deviation_deg))
    merged = []
    tried: set[int] = set()
    while True:
        area, nsum = _patch_stats(g, face_patch)
        pairs, seam_len = _patch_pairs(g, face_patch)
        painted = face_patch >= 0
        k = len(area)
        outline = np.bincount(face_patch[painted], g.perimeter[painted], minlength=k)
        same = (face_patch[g.pairs[:, 0]] == face_patch[g.pairs[:, 1]]) & (
            face_patch[g.pairs[:, 0]] >= 0
        )
        inside = np.bincount(face_patch[g.pairs[same, 0]], g.edge_len[same], minlength=k)
        width = 2.0 * area / np.maximum(outline - 2.0 * inside, 1e-12)
        done = False
        for p in np.argsort(width):
            if width[p] >= opt.min_patch_width_m:
                break
            key = int(face_patch[np.flatnonzero(face_patch == p)[0]])
            touch = (pairs == p).any(axis=1)
            if not touch.any() or key in tried:
                continue
            others = pairs[touch].sum(axis=1) - p
            # the neighbour sharing the longest seam (then the largest) whose union with the
            # strip stays within the deviation: the strip becomes the margin of its raster
            best = None
            for j in np.lexsort((-area[others], -seam_len[touch])):
                q = int(others[j])
                union = (face_patch == p) | (face_patch == q)
                if np.all(g.normals[union] @ _unit(nsum[p] + nsum[q]) >= cos_max - 1e-9):
                    best = q
                    break
            if best is not None:
                merged.append((float(width[p]), float(area[p])))
                face_patch = _compact(np.where(face_patch == p, best, face_patch))
                done = True
            if done:
                break
            tried.add(key)
        if not done:
            break
    if merged and notes is not None:
        notes.append(
            f"{len(merged)} strip patch(es) narrower than {opt.min_patch_width_m * 1e3:.0f} mm "
            f"(the spray width; {', '.join(f'{w * 1e3:.0f} mm' for w, _ in merged)}) merged "
            "into a neighbour"
        )
    return face_patch


def _reach_count(g, opt, face_patch, target, notes) -> np.ndarray:
    dev = opt.max_normal_deviation_deg
    while face_patch.max() + 1 < target and dev > 5.0:
        dev *= 0.75
        tighter = opt.model_copy(update={"max_normal_deviation_deg": dev})
        face_patch = _grow_and_merge(g, tighter)
    have = int(face_patch.max()) + 1
    if have < target:
        raise ConfigError(
            f"cannot split the surface into {target} patches: only {have} found even at "
            f"{dev:.1f} deg normal deviation (use labels= for a manual split)"
        )
    if dev != opt.max_normal_deviation_deg:
        notes.append(f"re-grown at {dev:.1f} deg normal deviation to reach {target} patches")
    while face_patch.max() + 1 > target:
        _, nsum = _patch_stats(g, face_patch)
        pairs, seam_len = _patch_pairs(g, face_patch)
        if len(pairs) == 0:
            raise ConfigError(
                f"cannot merge down to {target} patches: {face_patch.max() + 1} patches "
                "remain and none of them are adjacent"
            )
        # cost of a merge = the worst face deviation from the merged patch's mean normal
        members = np.argsort(face_patch, kind="stable")
        bounds = np.searchsorted(face_patch[members], np.arange(face_patch.max() + 2))
        face_normals = [g.normals[members[bounds[i] : bounds[i + 1]]] for i in range(len(nsum))]
        cost = np.empty(len(pairs))
        for j, (a, b) in enumerate(pairs):
            m = _unit(nsum[a] + nsum[b])
            cost[j] = -min((face_normals[a] @ m).min(), (face_normals[b] @ m).min())
        a, b = pairs[np.argmin(cost - 1e-9 * seam_len)]
        face_patch[face_patch == b] = a
        face_patch = _compact(face_patch)
    notes.append(f"target count {target} applied")
    return face_patch


def _compact(face_patch: np.ndarray) -> np.ndarray:
    out = np.full_like(face_patch, -1)
    painted = face_patch >= 0
    out[painted] = np.unique(face_patch[painted], return_inverse=True)[1]
    return out


def _build(wp: Workpiece, face_patch, opt, notes, whole_part: bool = False) -> Patches:
    mesh = wp.mesh
    areas = mesh.area_faces
    painted = face_patch >= 0
    k = int(face_patch.max()) + 1
    area = np.bincount(face_patch[painted], areas[painted], minlength=k)
    rank = np.argsort(-area, kind="stable")  # renumber by decreasing area
    relabel = np.empty(k, np.int64)
    relabel[rank] = np.arange(k)
    face_patch = np.where(painted, relabel[np.maximum(face_patch, 0)], -1)

    pairs = mesh.face_adjacency
    la, lb = face_patch[pairs[:, 0]], face_patch[pairs[:, 1]]
    sel = (la != lb) & (la >= 0) & (lb >= 0)
    key = np.column_stack([np.minimum(la[sel], lb[sel]), np.maximum(la[sel], lb[sel])])
    seam_edges = mesh.face_adjacency_edges[sel]
    na, nb = wp.face_normals[pairs[sel, 0]], wp.face_normals[pairs[sel, 1]]
    seam_angles = np.arccos(np.clip(np.einsum("ij,ij->i", na, nb), -1.0, 1.0))

    order = np.argsort(face_patch, kind="stable")
    start = np.searchsorted(face_patch[order], np.arange(k + 1))
    centroids = mesh.triangles_center
    normals, patches = [], []
    neighbours: dict[int, set[int]] = {i: set() for i in range(k)}
    for a, b in key:
        neighbours[int(a)].add(int(b))
        neighbours[int(b)].add(int(a))
    for i in range(k):
        faces = np.sort(order[start[i] : start[i + 1]])
        w = areas[faces]
        n = _unit((wp.face_normals[faces] * w[:, None]).sum(axis=0))
        cos = np.clip(wp.face_normals[faces] @ n, -1.0, 1.0)
        normals.append(n)
        patches.append(
            Patch(
                index=i,
                faces=faces,
                area_m2=float(w.sum()),
                normal=n,
                centroid=(centroids[faces] * w[:, None]).sum(axis=0) / w.sum(),
                max_deviation_deg=float(np.degrees(np.arccos(cos.min()))),
                neighbours=tuple(sorted(neighbours[i])),
            )
        )
    seams = []
    if len(key):
        uniq, inv = np.unique(key, axis=0, return_inverse=True)
        inv = inv.ravel()
        for s, (a, b) in enumerate(uniq):
            edges = seam_edges[inv == s]
            length = np.linalg.norm(mesh.vertices[edges[:, 0]] - mesh.vertices[edges[:, 1]], axis=1)
            seams.append(
                Seam(
                    patches=(int(a), int(b)),
                    edges=edges,
                    polylines=_chain(edges),
                    length_m=float(length.sum()),
                    dihedral_deg=float(np.degrees(seam_angles[inv == s].mean())),
                    angle_deg=float(np.degrees(np.arccos(np.clip(normals[a] @ normals[b], -1, 1)))),
                )
            )
    if whole_part:
        seams = []  # views overlap in space, they do not share seams to tune
    return Patches(wp, face_patch, tuple(patches), tuple(seams), opt, tuple(notes), whole_part)


def _chain(edges: np.ndarray) -> tuple[np.ndarray, ...]:
    """Split an edge set into vertex paths, breaking at ends and junctions (degree != 2)."""
    graph = nx.Graph()
    graph.add_edges_from(map(tuple, edges.tolist()))
    seen: set[frozenset] = set()
    out = []
    stops = [v for v, d in graph.degree() if d != 2]
    for s in stops:
        for nb in graph.neighbors(s):
            if frozenset((s, nb)) in seen:
                continue
            path = [s, nb]
            seen.add(frozenset((s, nb)))
            while graph.degree(path[-1]) == 2:
                nxt = next(v for v in graph.neighbors(path[-1]) if v != path[-2])
                if frozenset((path[-1], nxt)) in seen:
                    break
                seen.add(frozenset((path[-1], nxt)))
                path.append(nxt)
            out.append(np.array(path, dtype=np.int64))
    for cycle in nx.cycle_basis(
        graph.edge_subgraph(e for e in graph.edges if frozenset(e) not in seen)
    ):
        out.append(np.array([*cycle, cycle[0]], dtype=np.int64))
    return tuple(out)


def _unit(v: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(v)
    return v / norm if norm > 0 else v
