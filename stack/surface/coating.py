"""Film-thickness prediction on curved surfaces from a gun program (reference §4, evaluation).

A deposition model gives the rate f_p on a flat plate perpendicular to the gun axis at the
reference standoff h₀. For a surface point p (unit normal n) and a gun at g with unit axis a,
let w = p − g, h = w·a (axial distance) and ρ = |w − h a| (distance off the axis). The ray from
the gun through p crosses the reference plane at lateral position ρ₀ = ρ h₀/h. Conserving the
paint flux through the solid angle the ray sweeps gives

    f_s(p) = f_p(ρ₀) · (h₀/h)² · cos β / cos α,

with cos α = h/|w| (ray to gun axis) and cos β = n·(g − p)/|g − p| (ray to surface normal).
(h₀/h)² is the standoff correction, cos β / cos α the incidence correction; on the calibration
plate (h = h₀, n = −a) both are 1 and f_s = f_p. Points facing away (cos β ≤ 0), behind the gun
(h ≤ 0) or occluded from the gun (a ray cast from p towards g hits the part first) get no paint.

The film is Σ_j f_s(p; g_j) Δt_j over the gun samples j while the valve is open. Samples are
densified so the gun moves at most ``max_step_m`` between them. Every sample whose spray cone
reaches a point contributes, with no reach radius: f_p is zero outside the footprint's extent
R (``model.extent_m``) at h₀, so paint lands only inside the cone of half-angle atan(R/h₀)
around the gun axis, at any distance. Points are grouped in cubes (:class:`PointCells`); a
cube whose bounding sphere meets a sample's cone gives its points as candidates, the exact
f_s keeps those inside (a conservative test: nothing inside the cone is missed). Occlusion
rays are cast once per point and stretch of ``occlusion_stride`` samples (embree through
trimesh where installed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from stack.deposition.models import DepositionModel
from stack.errors import ConfigError

MAX_STEP_M = 0.004
#: edge of the cubes points are grouped in for the cone test, in footprint radii
CELL_RADII = 0.5
#: (gun samples x cubes) tested at once: bounds the memory of one chunk
_CONE_TESTS_PER_CHUNK = 2_000_000


@dataclass(frozen=True)
class SprayProgram:
    """Gun samples in time order: where the gun is, where it points, when, valve state.

    The valve state of sample i holds until sample i + 1 (as a control loop commands it).
    ``along`` orients non-circular footprints (the stroke direction; any vector not parallel
    to the axis will do).
    """

    positions: np.ndarray  # (N, 3) m
    axes: np.ndarray  # (N, 3) unit spray directions
    along: np.ndarray  # (N, 3)
    times_s: np.ndarray  # (N,) non-decreasing
    valve_open: np.ndarray  # (N,) bool

    @classmethod
    def from_samples(
        cls, positions: np.ndarray, axes: np.ndarray, times_s: np.ndarray, valve_open: np.ndarray
    ) -> SprayProgram:
        """Program from timed samples (e.g. a trajectory's TCP at the control period)."""
        positions = np.asarray(positions, float)
        times_s = np.asarray(times_s, float)
        if np.any(np.diff(times_s) < 0) or not np.all(np.isfinite(times_s)):
            raise ConfigError("spray program times must be finite and non-decreasing")
        return cls(positions, _unit(axes), _along(positions), times_s, np.asarray(valve_open, bool))

    @classmethod
    def from_speeds(
        cls,
        positions: np.ndarray,
        axes: np.ndarray,
        speed_m_s: np.ndarray,
        valve_open: np.ndarray,
        travel_speed_m_s: float = 1.0,
    ) -> SprayProgram:
        """Program for a gun following ``positions`` ideally at the given local speeds.

        Where the speed is not given (nan, air moves) the gun is assumed to travel at
        ``travel_speed_m_s``; with the valve shut that only affects the program's duration.
        """
        positions = np.asarray(positions, float)
        open_ = np.asarray(valve_open, bool)
        speed = np.asarray(speed_m_s, float)
        if np.any(~(speed[open_] > 0)):
            raise ConfigError("gun speed must be > 0 wherever the valve is open")
        speed = np.where(np.isfinite(speed) & (speed > 0), speed, travel_speed_m_s)
        seg = np.linalg.norm(np.diff(positions, axis=0), axis=1)
        seg_t = seg / (0.5 * (speed[1:] + speed[:-1]))
        times = np.concatenate([[0.0], np.cumsum(seg_t)])
        return cls(positions, _unit(axes), _along(positions), times, open_)

    def sub_samples(self, max_step_m: float = MAX_STEP_M):
        """Midpoints of sub-segments no longer than ``max_step_m`` on open-valve segments:
        (positions, axes, along, dwell_s) - each sub-sample stands for its slice of time."""
        p = self.positions
        if len(p) < 2:
            empty = np.zeros((0, 3))
            return empty, empty, empty, np.zeros(0)
        open_seg = np.flatnonzero(self.valve_open[:-1])
        seg = np.linalg.norm(p[open_seg + 1] - p[open_seg], axis=1)
        seg_time = self.times_s[open_seg + 1] - self.times_s[open_seg]
        pieces = np.maximum(np.ceil(seg / max_step_m), 1).astype(int)
        a = np.repeat(open_seg, pieces)
        starts = np.repeat(np.cumsum(pieces) - pieces, pieces)
        frac = ((np.arange(pieces.sum()) - starts + 0.5) / np.repeat(pieces, pieces))[:, None]
        positions = p[a] + frac * (p[a + 1] - p[a])
        axes = _unit(self.axes[a] + frac * (self.axes[a + 1] - self.axes[a]))
        along = self.along[a] + frac * (self.along[a + 1] - self.along[a])
        dwell = np.repeat(seg_time / pieces, pieces)
        return positions, axes, along, dwell

    @property
    def spray_time_s(self) -> float:
        dt = np.diff(self.times_s)
        return float(dt[self.valve_open[:-1]].sum())


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, float)
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    if np.any(norm == 0) or not np.all(np.isfinite(norm)):
        raise ConfigError("spray axes must be finite non-zero vectors")
    return v / norm


def _along(positions: np.ndarray) -> np.ndarray:
    if len(positions) < 2:
        return np.tile([1.0, 0.0, 0.0], (len(positions), 1))
    return np.gradient(positions, axis=0)


def footprint_rate(
    model: DepositionModel,
    points: np.ndarray,
    normals: np.ndarray,
    gun: np.ndarray,
    axis: np.ndarray,
    along: np.ndarray,
) -> np.ndarray:
    """f_s (µm/s) at surface points for gun poses, row by row (the formula in the module doc)."""
    al, ac = footprint_frames(axis, along)
    w = points - gun
    return _rate(model, w, np.einsum("ij,ij->i", w, axis), normals, al, ac)


def footprint_frames(axis: np.ndarray, along: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit 'along' (``along`` made perpendicular to the axis) and 'across' (axis × along)
    per gun sample: the frame the footprint's (across, along) coordinates are taken in."""
    al = along - np.einsum("ij,ij->i", along, axis)[:, None] * axis
    al_norm = np.linalg.norm(al, axis=1)
    fallback = np.cross(axis, np.where(np.abs(axis[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    al = np.where(al_norm[:, None] > 1e-9, al / np.maximum(al_norm, 1e-12)[:, None], fallback)
    al = al / np.linalg.norm(al, axis=1, keepdims=True)
    return al, np.cross(axis, al)


def _rate(model, w, h, normals, al, ac) -> np.ndarray:
    """f_s row by row from w = p − g and h = w·a, the footprint frame (al, ac) given."""
    dist = np.sqrt(np.einsum("ij,ij->i", w, w))
    h0 = model.standoff_m
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(h > 1e-6, h0 / h, 0.0)
        x0 = np.einsum("ij,ij->i", w, ac) * scale  # w·ac = lateral·ac: ac is normal to the axis
        y0 = np.einsum("ij,ij->i", w, al) * scale
        cos_alpha = np.where(dist > 0, h / dist, 0.0)
        cos_beta = np.where(dist > 0, -np.einsum("ij,ij->i", normals, w) / dist, 0.0)
        rate = model.rate_um_s(x0, y0) * scale**2 * cos_beta / cos_alpha
    ok = (h > 1e-6) & (cos_beta > 0) & (cos_alpha > 0)
    return np.where(ok, rate, 0.0)


def predict_thickness(
    model: DepositionModel,
    program: SprayProgram,
    points: np.ndarray,
    normals: np.ndarray,
    mesh: trimesh.Trimesh | None = None,
    max_step_m: float = MAX_STEP_M,
    occlusion_stride: int = 8,
    chunk: int = 256,
) -> np.ndarray:
    """Film thickness (µm) at ``points`` (unit ``normals``) laid by ``program``.

    With ``mesh`` given, paint that the part itself shadows is removed by ray casting.
    """
    points = np.asarray(points, float).reshape(-1, 3)
    guns, axes, along, dwell = program.sub_samples(max_step_m)
    film = np.zeros(len(points))
    for i, j, rate in deposition_pairs(
        model, guns, axes, along, points, _unit(normals), mesh, occlusion_stride, chunk
    ):
        film += np.bincount(i, weights=rate * dwell[j], minlength=len(points))
    return film


@dataclass(frozen=True)
class FilmPairs:
    """Every (point, gun sample) pair that gets paint, with its rate: the film of a program
    with the same path at other speeds is a weighted sum of these (the samples are placed by
    the path alone), so re-timing a path does not search or ray-cast again."""

    point: np.ndarray  # (K,) point index
    sample: np.ndarray  # (K,) index into program.sub_samples(max_step_m)
    rate_um_s: np.ndarray  # (K,)
    n_points: int
    max_step_m: float

    @classmethod
    def of(
        cls,
        model: DepositionModel,
        program: SprayProgram,
        points: np.ndarray,
        normals: np.ndarray,
        mesh: trimesh.Trimesh | None = None,
        max_step_m: float = MAX_STEP_M,
        **search,
    ) -> FilmPairs:
        """The pairs of ``program`` (``search``: occlusion_stride, chunk of
        :func:`deposition_pairs`)."""
        points = np.asarray(points, float).reshape(-1, 3)
        guns, axes, along, _ = program.sub_samples(max_step_m)
        found = list(
            deposition_pairs(model, guns, axes, along, points, _unit(normals), mesh, **search)
        )
        i, j, rate = (
            (np.concatenate(x) for x in zip(*found, strict=True))
            if found
            else (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
        )
        return cls(i, j, rate, len(points), max_step_m)

    def film_um(self, program: SprayProgram) -> np.ndarray:
        """Film (µm) of ``program``, which must follow the path the pairs were found for."""
        dwell = program.sub_samples(self.max_step_m)[3]
        return np.bincount(
            self.point, weights=self.rate_um_s * dwell[self.sample], minlength=self.n_points
        )


def deposition_pairs(
    model: DepositionModel,
    guns: np.ndarray,
    axes: np.ndarray,
    along: np.ndarray,
    points: np.ndarray,
    normals: np.ndarray,
    mesh: trimesh.Trimesh | None = None,
    occlusion_stride: int = 8,
    chunk: int = 256,
):
    """Yield (point index i, gun sample j, rate f_s in µm/s) for every pair that gets paint,
    in chunks of gun samples; occluded pairs are dropped when ``mesh`` is given."""
    if len(guns) == 0 or len(points) == 0:
        return
    cells = PointCells(points, CELL_RADII * max(model.extent_m), normals)
    tan_half = cone_tangent(model)
    al, ac = footprint_frames(axes, along)
    ray = mesh.ray if mesh is not None else None
    chunk = max(1, min(chunk, _CONE_TESTS_PER_CHUNK // len(cells)))
    for start in range(0, len(guns), chunk):
        idx = np.arange(start, min(start + chunk, len(guns)))
        local, i = cells.candidates(guns[idx], axes[idx], tan_half)
        if len(i) == 0:
            continue
        j = idx[local]
        w = points[i] - guns[j]
        h = np.einsum("ij,ij->i", w, axes[j])
        # inside the cone (a cheap first cut: the cube test passes whole cubes)
        near = (h > 1e-6) & (np.einsum("ij,ij->i", w, w) <= (1.0 + tan_half**2) * h * h + 1e-18)
        i, j, w, h = i[near], j[near], w[near], h[near]
        rate = _rate(model, w, h, normals[i], al[j], ac[j])
        keep = rate > 0
        i, j, rate = i[keep], j[keep], rate[keep]
        if ray is not None and len(i):
            visible = _visible(ray, points, normals, guns, i, j, occlusion_stride)
            i, j, rate = i[visible], j[visible], rate[visible]
        yield i, j, rate


def cone_tangent(model: DepositionModel) -> float:
    """tan of the spray cone's half-angle: the footprint's largest half-width over h₀."""
    return max(model.extent_m) / model.standoff_m


class PointCells:
    """Surface points grouped in cubes of edge ``cell_m`` and by the axis their normal is
    closest to, and those cells in blocks of ``BLOCK_CELLS``³ cubes, each with a bounding
    sphere and a cone bounding its normals, so the points a spray sample can paint are found
    without a reach radius: blocks are tested against the sample's spray cone (and whether any
    normal in them can face the gun) first, then the cells of the blocks that pass, and the
    points of the cells that pass are candidates. The tests are conservative: no point the
    sample paints is left out."""

    BLOCK_CELLS = 4

    def __init__(self, points: np.ndarray, cell_m: float, normals: np.ndarray | None = None):
        points = np.asarray(points, float)
        normals = np.zeros_like(points) if normals is None else _unit(normals)
        bucket = np.argmax(np.hstack([normals, -normals]), axis=1)[:, None]
        key = np.hstack([np.floor(points / cell_m), bucket])
        self.order, self.starts, self.counts = _groups(key)
        self.centres, self.radii = _bounding_spheres(points[self.order], self.starts, self.counts)
        self.normal, self.sin_spread, self.cos_spread = _normal_cones(
            normals[self.order], self.starts, self.counts
        )
        cell_bucket = bucket[self.order][self.starts]
        block_key = np.hstack([np.floor(self.centres / (cell_m * self.BLOCK_CELLS)), cell_bucket])
        self.block_order, self.block_starts, self.block_counts = _groups(block_key)
        bo = self.block_order
        self.block_centres, self.block_radii = _bounding_spheres(
            self.centres[bo], self.block_starts, self.block_counts, self.radii[bo]
        )
        spread = np.arctan2(self.sin_spread[bo], self.cos_spread[bo])
        self.block_normal, self.block_sin, self.block_cos = _normal_cones(
            self.normal[bo], self.block_starts, self.block_counts, spread
        )

    def __len__(self) -> int:
        return len(self.block_counts)

    def candidates(
        self, guns: np.ndarray, axes: np.ndarray, tan_half: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """(sample j, point i) for the points of every cell whose bounding sphere meets the
        cone of sample j (apex at the gun, around its axis, half-angle atan ``tan_half``) and
        may hold a normal facing the gun."""
        cos_t, sin_t = 1.0 / np.hypot(1.0, tan_half), tan_half / np.hypot(1.0, tan_half)
        v = self.block_centres[None, :, :] - guns[:, None, :]  # (G, B, 3)
        r = self.block_radii[None, :]
        hit = _meets_cone(v, axes[:, None, :], r, cos_t, sin_t) & _may_face(
            v, r, self.block_normal[None], self.block_sin[None], self.block_cos[None]
        )
        j, b = np.nonzero(hit)
        j, pos = _expand(j, self.block_starts[b], self.block_counts[b])
        cell = self.block_order[pos]
        v, r = self.centres[cell] - guns[j], self.radii[cell]
        keep = _meets_cone(v, axes[j], r, cos_t, sin_t) & _may_face(
            v, r, self.normal[cell], self.sin_spread[cell], self.cos_spread[cell]
        )
        j, cell = j[keep], cell[keep]
        j, pos = _expand(j, self.starts[cell], self.counts[cell])
        return j, self.order[pos]

    def reached(self, guns: np.ndarray, axes: np.ndarray, tan_half: float) -> np.ndarray:
        """Indices of the points some sample may paint (sorted, unique)."""
        if len(guns) == 0:
            return np.zeros(0, dtype=np.int64)
        step = max(1, _CONE_TESTS_PER_CHUNK // len(self))
        found = [
            self.candidates(guns[s : s + step], axes[s : s + step], tan_half)[1]
            for s in range(0, len(guns), step)
        ]
        return np.unique(np.concatenate(found))


def _normal_cones(normals, starts, counts, spread=None):
    """Per group of consecutive unit ``normals`` (with angular ``spread`` each, radians): the
    mean direction and sin, cos of the largest angle from it (a full sphere when the group's
    normals do not fit a cone, or are zero)."""
    total = np.add.reduceat(normals, starts, axis=0)
    norm = np.linalg.norm(total, axis=1, keepdims=True)
    mean = np.where(norm > 1e-9, total / np.maximum(norm, 1e-300), 0.0)
    cos = np.clip(np.einsum("ij,ij->i", normals, np.repeat(mean, counts, axis=0)), -1.0, 1.0)
    angle = np.arccos(cos) + (0.0 if spread is None else spread)
    widest = np.maximum.reduceat(angle, starts) + 1e-6
    widest = np.where((norm[:, 0] > 1e-9) & (widest < np.pi / 2), widest, np.pi / 2)
    return mean, np.sin(widest), np.cos(widest)


def _may_face(v, radii, normal, sin_spread, cos_spread) -> np.ndarray:
    """Whether some point of the spheres (centre offset ``v`` from the gun) with a normal in
    the cone (``normal``, spread) can face the gun: the angle between the normal and the way
    to the gun is below 90 deg plus the spread plus the angle the sphere subtends. A spread
    of 90 deg or more (a mixed cell) always passes."""
    dist = np.sqrt(np.einsum("...k,...k->...", v, v))
    with np.errstate(invalid="ignore", divide="ignore"):
        sin_d = np.minimum(radii / dist, 1.0)
    cos_d = np.sqrt(1.0 - sin_d**2)
    limit = sin_spread * cos_d + cos_spread * sin_d  # sin(spread + subtended)
    facing = -np.einsum("...k,...k->...", v, normal)  # n · (gun - centre)
    return (dist <= radii) | (cos_spread <= 1e-6) | (facing > -dist * limit)


def _groups(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows grouped by equal integer key: (order, group starts in it, group sizes)."""
    _, group, counts = np.unique(
        keys.astype(np.int64), axis=0, return_inverse=True, return_counts=True
    )
    order = np.argsort(group.ravel(), kind="stable")
    return order, np.concatenate([[0], np.cumsum(counts)[:-1]]), counts


def _bounding_spheres(points, starts, counts, point_radii=None):
    """Centre (box centre) and radius of each group of consecutive ``points`` (or spheres)."""
    centres = 0.5 * (
        np.minimum.reduceat(points, starts, axis=0) + np.maximum.reduceat(points, starts, axis=0)
    )
    spread = np.linalg.norm(points - np.repeat(centres, counts, axis=0), axis=1)
    if point_radii is not None:
        spread = spread + point_radii
    return centres, np.maximum.reduceat(spread, starts) + 1e-9


def _meets_cone(v, axes, radii, cos_t: float, sin_t: float) -> np.ndarray:
    """Whether spheres (centre offset ``v`` from the apex) meet the cone around ``axes``:
    the angle off the axis is at most the half-angle plus the angle the sphere subtends."""
    dist = np.sqrt(np.einsum("...k,...k->...", v, v))
    axial = np.einsum("...k,...k->...", v, axes)
    with np.errstate(invalid="ignore", divide="ignore"):
        sin_d = np.minimum(radii / dist, 1.0)
    limit = cos_t * np.sqrt(1.0 - sin_d**2) - sin_t * sin_d  # cos(half-angle + subtended)
    return (dist <= radii) | (axial >= dist * limit)


def _expand(owner: np.ndarray, starts: np.ndarray, counts: np.ndarray):
    """For each (owner, start, count) the owner repeated and positions start .. start+count-1."""
    total = int(counts.sum())
    offset = np.repeat(starts - (np.cumsum(counts) - counts), counts)
    return np.repeat(owner, counts), offset + np.arange(total)


def _visible(ray, points, normals, guns, i, j, stride) -> np.ndarray:
    """Whether the straight line from point i to gun sample j is free of the part."""
    key = i.astype(np.int64) * (len(guns) // stride + 2) + j // stride
    unique, inverse = np.unique(key, return_inverse=True)
    first = np.zeros(len(unique), dtype=np.int64)
    first[inverse[::-1]] = np.arange(len(key))[::-1]
    pi, gj = i[first], j[first]
    offset = 1e-4
    origins = points[pi] + offset * normals[pi]
    to_gun = guns[gj] - origins
    length = np.linalg.norm(to_gun, axis=1)
    directions = to_gun / length[:, None]
    blocked = np.zeros(len(unique), dtype=bool)
    locations, ray_index, _ = ray.intersects_location(origins, directions, multiple_hits=False)
    if len(ray_index):
        hit_dist = np.linalg.norm(locations - origins[ray_index], axis=1)
        # a point on a concave corner lies on the wall too: its ray starts inside that wall
        far = hit_dist > 2 * offset
        blocked[ray_index[far & (hit_dist < length[ray_index] - 1e-4)]] = True
    return ~blocked[inverse]


@dataclass(frozen=True)
class ThicknessStats:
    """Film statistics at a set of points (µm)."""

    mean: float
    min: float
    max: float
    std: float
    within_tolerance_fraction: float
    samples: int

    @classmethod
    def of(cls, film_um: np.ndarray, target_um: float, tolerance_um: float) -> ThicknessStats:
        film_um = np.asarray(film_um, float)
        if film_um.size == 0:
            raise ConfigError("no sample points to evaluate the coating at")
        inside = np.abs(film_um - target_um) <= tolerance_um
        return cls(
            float(film_um.mean()),
            float(film_um.min()),
            float(film_um.max()),
            float(film_um.std()),
            float(inside.mean()),
            int(film_um.size),
        )

    def to_json(self) -> dict:
        return {
            "mean": self.mean,
            "min": self.min,
            "max": self.max,
            "std": self.std,
            "within_tolerance_fraction": self.within_tolerance_fraction,
            "samples": self.samples,
        }


def _kmeans_pp_seeds(points: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """k-means++ seeding (Arthur & Vassilvitskii 2007): each seed drawn with probability
    ∝ the squared distance to the nearest seed so far. The nearest distances are kept and
    updated per new seed, O(n k) (scipy's ``minit="++"`` recomputes them from every seed,
    O(n k²): half a second for the 200 gauge points of a hood)."""
    seeds = np.empty((k, points.shape[1]))
    seeds[0] = points[rng.integers(len(points))]
    d2 = np.einsum("ij,ij->i", points - seeds[0], points - seeds[0])
    for i in range(1, k):
        cum = np.cumsum(d2)
        pick = min(int(np.searchsorted(cum, rng.random() * cum[-1])), len(points) - 1)
        seeds[i] = points[pick]
        diff = points - seeds[i]
        np.minimum(d2, np.einsum("ij,ij->i", diff, diff), out=d2)
    return seeds


def even_surface_samples(
    mesh: trimesh.Trimesh,
    vertex_normals: np.ndarray,
    faces: np.ndarray,
    count: int = 200,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """``count`` points spread evenly over the given faces (k-means centroids of dense area
    samples, snapped back onto those faces), with their interpolated vertex normals.

    Centroids sit about half a cell inside the painted boundary, as a gauge operator would
    place them; the paper measures at 200 such points.
    """
    from scipy.cluster.vq import kmeans2

    faces = np.asarray(faces)
    if len(faces) == 0:
        raise ConfigError("no painted faces to sample the coating on")
    sub = mesh.submesh([faces], append=True, repair=False)
    dense, _ = trimesh.sample.sample_surface(sub, max(40 * count, 8000), seed=seed)
    start = _kmeans_pp_seeds(dense, min(count, len(dense)), np.random.default_rng(seed))
    centroids, _ = kmeans2(dense, start, minit="matrix")
    closest, _, tri = trimesh.proximity.closest_point(sub, centroids)
    bary = trimesh.triangles.points_to_barycentric(sub.triangles[tri], closest)
    vn = np.asarray(vertex_normals)[mesh.faces[faces[tri]]]
    normals = _unit(np.einsum("ij,ijk->ik", bary, vn))
    return closest, normals


def plot_thickness_map(
    mesh: trimesh.Trimesh,
    faces: np.ndarray,
    vertex_film_um: np.ndarray,
    target_um: float,
    tolerance_um: float,
    path,
    title: str = "",
    samples: np.ndarray | None = None,
    sample_film_um: np.ndarray | None = None,
) -> None:
    """Heat-map of the painted faces coloured by film thickness (oblique view and plan view).

    ``vertex_film_um`` is indexed like ``mesh.vertices``. The colour scale is centred on the
    target and spans target ± 2·tolerance so out-of-tolerance areas stand out.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from stack.io import save_figure_atomic

    faces = np.asarray(faces)
    tri = mesh.vertices[mesh.faces[faces]]
    face_film = np.asarray(vertex_film_um)[mesh.faces[faces]].mean(axis=1)
    norm = matplotlib.colors.Normalize(target_um - 2 * tolerance_um, target_um + 2 * tolerance_um)
    cmap = matplotlib.colormaps["RdYlBu_r"]
    fig = plt.figure(figsize=(13, 5.5))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax3.add_collection3d(
        Poly3DCollection(tri, facecolors=cmap(norm(face_film)), edgecolors="none", linewidths=0)
    )
    lo, hi = tri.reshape(-1, 3).min(0), tri.reshape(-1, 3).max(0)
    centre, half = (lo + hi) / 2, (hi - lo).max() / 2
    for setter, c in zip((ax3.set_xlim, ax3.set_ylim, ax3.set_zlim), centre, strict=True):
        setter(c - half, c + half)
    ax3.view_init(elev=35, azim=-60)
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    ax2 = fig.add_subplot(1, 2, 2)
    xy = mesh.vertices[:, :2]
    ax2.tripcolor(xy[:, 0], xy[:, 1], mesh.faces[faces], facecolors=face_film, cmap=cmap, norm=norm)
    if samples is not None:
        inside = np.abs(np.asarray(sample_film_um) - target_um) <= tolerance_um
        ax2.scatter(*samples[inside, :2].T, s=6, c="k", marker="o", label="sample in tolerance")
        ax2.scatter(*samples[~inside, :2].T, s=24, c="m", marker="x", label="sample out")
        ax2.legend(loc="upper right", fontsize=7)
    ax2.set_aspect("equal")
    ax2.set_xlabel("x (m)")
    ax2.set_ylabel("y (m)")
    ax2.set_title("plan view")
    fig.colorbar(matplotlib.cm.ScalarMappable(norm, cmap), ax=ax2, label="film thickness (µm)")
    fig.suptitle(title or "predicted film thickness")
    # fixed margins: tight_layout draws the whole figure once more to measure it (0.3 s)
    fig.subplots_adjust(left=0.03, right=0.97, top=0.9, bottom=0.1, wspace=0.12)
    save_figure_atomic(path, lambda tmp, fmt: fig.savefig(tmp, format=fmt, dpi=110))
    plt.close(fig)


def plot_thickness_histogram(
    film_um: np.ndarray, target_um: float, tolerance_um: float, path, title: str = ""
) -> None:
    """Histogram of film thickness with the tolerance band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from stack.io import save_figure_atomic

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.axvspan(target_um - tolerance_um, target_um + tolerance_um, color="tab:green", alpha=0.12)
    ax.axvline(target_um, color="tab:green")
    ax.hist(np.asarray(film_um), bins=60, color="tab:blue")
    ax.set_xlabel("film thickness (µm)")
    ax.set_ylabel("points")
    ax.set_title(title or "film thickness")
    fig.tight_layout()
    save_figure_atomic(path, lambda tmp, fmt: fig.savefig(tmp, format=fmt, dpi=110))
    plt.close(fig)


@dataclass(frozen=True)
class AreaFilm:
    """Film judged over the whole painted surface, not only at gauge points.

    From points spread uniformly by area over the painted faces (each stands for an equal
    share of the area) plus every painted vertex for the extremes: ``in_tolerance`` is the
    area share within target ± tolerance; ``min_at`` / ``max_at`` are where the thinnest and
    thickest film is (m). ``film_on_part_ml`` is the film volume (1 µm·m² = 1 mL).
    """

    area_m2: float
    in_tolerance: float
    mean_um: float
    std_um: float
    min_um: float
    min_at: tuple[float, float, float]
    max_um: float
    max_at: tuple[float, float, float]
    film_on_part_ml: float
    samples: int

    def to_json(self) -> dict:
        return {
            "area_m2": self.area_m2,
            "in_tolerance_area_fraction": self.in_tolerance,
            "mean_um": self.mean_um,
            "std_um": self.std_um,
            "min_um": self.min_um,
            "min_at_m": list(self.min_at),
            "max_um": self.max_um,
            "max_at_m": list(self.max_at),
            "film_on_part_ml": self.film_on_part_ml,
            "area_samples": self.samples,
        }

    @classmethod
    def of(
        cls,
        area_m2: float,
        points: np.ndarray,
        film_um: np.ndarray,
        extra_points: np.ndarray,
        extra_film_um: np.ndarray,
        target_um: float,
        tolerance_um: float,
    ) -> AreaFilm:
        """``points`` uniform by area; ``extra_*`` (vertices) only count for min and max."""
        film_um = np.asarray(film_um, float)
        if film_um.size == 0:
            raise ConfigError("no area samples to judge the coating on")
        allp = np.vstack([points, extra_points])
        allf = np.concatenate([film_um, extra_film_um])
        lo, hi = int(np.argmin(allf)), int(np.argmax(allf))
        mean = float(film_um.mean())
        return cls(
            area_m2=float(area_m2),
            in_tolerance=float(np.mean(np.abs(film_um - target_um) <= tolerance_um)),
            mean_um=mean,
            std_um=float(film_um.std()),
            min_um=float(allf[lo]),
            min_at=tuple(round(float(c), 4) for c in allp[lo]),
            max_um=float(allf[hi]),
            max_at=tuple(round(float(c), 4) for c in allp[hi]),
            film_on_part_ml=mean * float(area_m2),
            samples=int(film_um.size),
        )


def area_samples(
    mesh: trimesh.Trimesh,
    vertex_normals: np.ndarray,
    faces: np.ndarray,
    count: int = 5000,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """``count`` points uniformly random by area over ``faces``, with interpolated normals."""
    faces = np.asarray(faces)
    sub = mesh.submesh([faces], append=True, repair=False)
    points, tri = trimesh.sample.sample_surface(sub, count, seed=seed)
    bary = trimesh.triangles.points_to_barycentric(sub.triangles[tri], points)
    vn = np.asarray(vertex_normals)[mesh.faces[faces[tri]]]
    return points, _unit(np.einsum("ij,ijk->ik", bary, vn))
