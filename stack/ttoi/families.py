"""Benchmark instance families the default solver was not developed on (issue 22).

:mod:`stack.ttoi.instances` makes one kind of instance (rasters of 5-40 strokes, randomly
turned); a solver tuned on it learns its quirks.  These generators are written from a
one-line description of each family, independently of it:

``uniform``     segments with midpoints uniform in a box, directions uniform on the sphere,
                lengths uniform in 5-50 cm: no structure at all;
``clustered``   Gaussian clusters of segments whose sizes differ by orders of magnitude
                (1 to an eighth of all segments; 1-40 cm spread), half of them with a common
                direction (a pile of parallel parts), half random;
``rasters``     long thin rasters: strips of 2-6 very long strokes (1-4 m, sills and pillars)
                and strips rastered across (hundreds of 5-20 cm strokes along a 0.5-3 m
                strip), lying in the principal planes of a car-sized volume;
``multiscale``  raster patches whose size is log-uniform from 5 mm to 2 m in one instance,
                small ones mostly placed on or near a bigger one (clips and bosses on a panel);
``corpus``      the stroke sets the planner makes for the corpus parts
                (:mod:`stack.surface.corpus` through ``plan_paths``), copies laid out on a
                skid (turned by multiples of 90 deg about the vertical), gun home beside it;
                the air-move cost with the planner's retract.

Every generator is seeded (``numpy.random.default_rng``) and returns a :class:`SegmentSet`
in metres; :func:`segment_set_json` / :func:`load_segment_set` write and read the files
the benchmark keeps (``benchmarks/ttoi_instances/``).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stack.errors import ConfigError
from stack.ttoi.costs import AirMoveCost, EuclideanCost, cost_matrix
from stack.ttoi.graph import Instance, endpoint_instance

#: a car-sized working volume (m)
VOLUME_M = (4.5, 1.8, 1.4)


@dataclass(frozen=True)
class SegmentSet:
    """Segments of one instance (m): ``starts[k]`` -> ``ends[k]``, ``group[k]`` its patch
    or cluster.  ``lengths`` (None: the chords), ``start_axes`` / ``end_axes`` (spray
    directions; None: unknown, the cost is then Euclidean) and ``home`` are optional;
    ``retract`` (m) is the air-move retract used when the axes are known."""

    family: str
    seed: int
    starts: np.ndarray
    ends: np.ndarray
    group: np.ndarray
    lengths: np.ndarray | None = None
    start_axes: np.ndarray | None = None
    end_axes: np.ndarray | None = None
    home: np.ndarray | None = None
    retract: float = 0.05
    matrix: np.ndarray | None = None  # a stored cost matrix (e.g. air moves around a part)

    @property
    def n(self) -> int:
        return int(len(self.starts))

    def instance(self) -> Instance:
        return endpoint_instance(
            self.starts,
            self.ends,
            lengths=self.lengths,
            start_axes=self.start_axes,
            end_axes=self.end_axes,
            home=self.home,
            min_length=1e-12,
        )

    def cost(self):
        """The transition cost the family is meant with: a stored matrix if there is one,
        the planner's air move (retract along the spray axis, straight move, approach) when
        axes are known, else Euclidean."""
        if self.matrix is not None:
            return lambda points, axes: self.matrix
        if self.start_axes is None:
            return EuclideanCost()
        return AirMoveCost(retract=self.retract)

    def cost_matrix(self, inst: Instance | None = None) -> np.ndarray:
        inst = inst or self.instance()
        return cost_matrix(self.cost(), inst.points, inst.axes)


def _unit_vectors(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation (Shoemake's quaternion method)."""
    u1, u2, u3 = rng.random(3)
    a, b = np.sqrt(1 - u1), np.sqrt(u1)
    w, x = a * np.sin(2 * np.pi * u2), a * np.cos(2 * np.pi * u2)
    y, z = b * np.sin(2 * np.pi * u3), b * np.cos(2 * np.pi * u3)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _check_n(n: int) -> int:
    if int(n) < 1:
        raise ConfigError(f"an instance needs at least 1 segment, got {n}")
    return int(n)


def uniform(n: int, seed: int = 0, box=(2.0, 1.5, 1.0), length=(0.05, 0.5)) -> SegmentSet:
    """``n`` segments, midpoints uniform in ``box`` (m), directions uniform, lengths uniform."""
    rng = np.random.default_rng(seed)
    n = _check_n(n)
    mid = rng.random((n, 3)) * np.asarray(box, float)
    half = 0.5 * rng.uniform(*length, n)[:, None] * _unit_vectors(rng, n)
    return SegmentSet("uniform", seed, mid - half, mid + half, np.arange(n))


def _cluster_sizes(n: int, rng: np.random.Generator) -> list[int]:
    """Log-uniform sizes from 1 to max(1, n // 8), summing to ``n``."""
    top = max(1, n // 8)
    sizes: list[int] = []
    while sum(sizes) < n:
        k = int(np.exp(rng.uniform(0.0, np.log(top + 1))))
        sizes.append(max(1, min(k, n - sum(sizes))))
    return sizes


def clustered(n: int, seed: int = 0, volume=VOLUME_M) -> SegmentSet:
    """Clusters of very different sizes: count log-uniform in 1 .. n/8, spread (the
    cluster's standard deviation) log-uniform in 1-40 cm, segment lengths 0.3-1.5 x the
    spread; half the clusters share one direction, the others are random."""
    rng = np.random.default_rng(seed)
    n = _check_n(n)
    starts, ends, group = [], [], []
    for g, m in enumerate(_cluster_sizes(n, rng)):
        centre = rng.random(3) * np.asarray(volume, float)
        spread = float(np.exp(rng.uniform(np.log(0.01), np.log(0.40))))
        mid = centre + spread * rng.normal(size=(m, 3))
        if rng.random() < 0.5:
            d = np.repeat(_unit_vectors(rng, 1), m, axis=0)
        else:
            d = _unit_vectors(rng, m)
        half = 0.5 * spread * rng.uniform(0.3, 1.5, m)[:, None] * d
        starts.append(mid - half)
        ends.append(mid + half)
        group.append(np.full(m, g))
    return SegmentSet("clustered", seed, np.vstack(starts), np.vstack(ends), np.concatenate(group))


def _frame(rng: np.random.Generator, tilt_deg: float) -> np.ndarray:
    """Columns (long axis, across axis, normal): a principal plane of the volume, its long
    axis along one of the plane's two axes, tilted by up to ``tilt_deg`` about the normal."""
    axes = np.eye(3)[rng.permutation(3)]
    t = np.radians(rng.uniform(-tilt_deg, tilt_deg))
    u = np.cos(t) * axes[0] + np.sin(t) * axes[1]
    v = -np.sin(t) * axes[0] + np.cos(t) * axes[1]
    return np.stack([u, v, axes[2]], axis=1)


def rasters(n: int, seed: int = 0, volume=VOLUME_M) -> SegmentSet:
    """Long thin rasters.  Half the strips are run *along* (2-6 strokes of 1-4 m, 20-40 mm
    apart), half *across* (strokes of 5-20 cm, 20-50 mm apart, along a 0.5-3 m strip); each
    strip lies in a principal plane (tilted up to 5 deg) at a uniform place in ``volume``;
    a strip's strokes are stored all one way or alternating (both happen upstream)."""
    rng = np.random.default_rng(seed)
    n = _check_n(n)
    starts, ends, group = [], [], []
    left, g = n, 0
    while left > 0:
        if rng.random() < 0.5:
            m = int(rng.integers(2, 7))
            length = rng.uniform(1.0, 4.0)
            spacing = rng.uniform(0.02, 0.04)
        else:
            strip = rng.uniform(0.5, 3.0)
            spacing = rng.uniform(0.02, 0.05)
            m = max(2, int(strip / spacing))
            length = rng.uniform(0.05, 0.20)
        m = min(m, left)
        F = _frame(rng, 5.0)
        if rng.random() < 0.5:  # across: the strokes run along the frame's second axis
            F = F[:, [1, 0, 2]]
        centre = rng.random(3) * np.asarray(volume, float)
        v = (np.arange(m) - 0.5 * (m - 1)) * spacing
        s = np.stack([np.full(m, -0.5 * length), v, np.zeros(m)], axis=1)
        e = np.stack([np.full(m, 0.5 * length), v, np.zeros(m)], axis=1)
        if rng.random() < 0.5:  # boustrophedon as stored by a raster stage
            s[1::2], e[1::2] = e[1::2].copy(), s[1::2].copy()
        starts.append(centre + s @ F.T)
        ends.append(centre + e @ F.T)
        group.append(np.full(m, g))
        left -= m
        g += 1
    return SegmentSet("rasters", seed, np.vstack(starts), np.vstack(ends), np.concatenate(group))


def multiscale(n: int, seed: int = 0, volume=(3.0, 2.0, 1.5)) -> SegmentSet:
    """Raster patches whose side s is log-uniform in 5 mm .. 2 m: 3-30 strokes of
    0.6-1 s, spaced s / strokes, randomly turned.  A patch under 10 cm sits, 60 % of the
    time, within 20 cm of an earlier bigger patch (a clip on a panel), else anywhere."""
    rng = np.random.default_rng(seed)
    n = _check_n(n)
    starts, ends, group, placed = [], [], [], []
    left, g = n, 0
    while left > 0:
        side = float(np.exp(rng.uniform(np.log(0.005), np.log(2.0))))
        m = min(int(rng.integers(3, 31)), left)
        length = side * rng.uniform(0.6, 1.0, m)
        spacing = side / max(m, 1)
        big = [c for c, s in placed if s > side]
        if side < 0.1 and big and rng.random() < 0.6:
            centre = big[int(rng.integers(len(big)))] + rng.uniform(-0.2, 0.2, 3)
        else:
            centre = rng.random(3) * np.asarray(volume, float)
        R = _rotation(rng)
        v = (np.arange(m) - 0.5 * (m - 1)) * spacing
        s = np.stack([-0.5 * length, v, np.zeros(m)], axis=1)
        e = np.stack([0.5 * length, v, np.zeros(m)], axis=1)
        starts.append(centre + s @ R.T)
        ends.append(centre + e @ R.T)
        group.append(np.full(m, g))
        placed.append((centre, side))
        left -= m
        g += 1
    return SegmentSet("multiscale", seed, np.vstack(starts), np.vstack(ends), np.concatenate(group))


@dataclass(frozen=True)
class StrokeSet:
    """One part's strokes as the planner made them (m): ends, spray axes at the ends,
    lengths along the stroke."""

    name: str
    starts: np.ndarray
    ends: np.ndarray
    start_axes: np.ndarray
    end_axes: np.ndarray
    lengths: np.ndarray

    @classmethod
    def from_strokes(cls, name: str, strokes: Sequence) -> StrokeSet:
        return cls(
            name,
            np.array([s.points[0] for s in strokes]),
            np.array([s.points[-1] for s in strokes]),
            np.array([s.axes[0] for s in strokes]),
            np.array([s.axes[-1] for s in strokes]),
            np.array([s.length_m for s in strokes]),
        )

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "starts": _round(self.starts),
            "ends": _round(self.ends),
            "start_axes": _round(self.start_axes),
            "end_axes": _round(self.end_axes),
            "lengths": [round(float(x), 7) for x in self.lengths],
        }

    @classmethod
    def from_json(cls, d: dict) -> StrokeSet:
        return cls(
            d["name"],
            *(np.array(d[k], float) for k in ("starts", "ends", "start_axes", "end_axes")),
            np.array(d["lengths"], float),
        )


def corpus_skid(
    parts: Sequence[StrokeSet],
    n: int,
    seed: int = 0,
    row_m: float = 4.0,
    gap_m: float = 0.3,
    retract: float = 0.05,
) -> SegmentSet:
    """Copies of the parts' stroke sets laid out on a skid in rows of ``row_m``, ``gap_m``
    apart, in a seeded random order, each turned about the vertical by a multiple of 90 deg,
    until ``n`` strokes (the last copy keeps only the strokes that fit).  The gun's home is
    1 m beside the skid's middle, 1.2 m up."""
    rng = np.random.default_rng(seed)
    n = _check_n(n)
    if not parts:
        raise ConfigError("corpus skid: no stroke sets given")
    cols = {k: [] for k in ("s", "e", "sa", "ea", "L", "g")}
    x = y = row_depth = 0.0
    left, g = n, 0
    while left > 0:
        p = parts[int(rng.integers(len(parts)))]
        k = int(rng.integers(4))
        c, s_ = np.cos(k * np.pi / 2), np.sin(k * np.pi / 2)
        R = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
        pts = np.vstack([p.starts, p.ends]) @ R.T
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        width, depth = hi[:2] - lo[:2]
        if x > 0 and x + width > row_m:
            x, y, row_depth = 0.0, y + row_depth + gap_m, 0.0
        shift = np.array([x - lo[0], y - lo[1], -lo[2]])
        m = min(len(p.starts), left)
        cols["s"].append(p.starts[:m] @ R.T + shift)
        cols["e"].append(p.ends[:m] @ R.T + shift)
        cols["sa"].append(p.start_axes[:m] @ R.T)
        cols["ea"].append(p.end_axes[:m] @ R.T)
        cols["L"].append(p.lengths[:m])
        cols["g"].append(np.full(m, g))
        x += width + gap_m
        row_depth = max(row_depth, depth)
        left -= m
        g += 1
    s = np.vstack(cols["s"])
    home = np.array([0.5 * row_m, -1.0, 1.2])
    return SegmentSet(
        "corpus",
        seed,
        s,
        np.vstack(cols["e"]),
        np.concatenate(cols["g"]),
        lengths=np.concatenate(cols["L"]),
        start_axes=np.vstack(cols["sa"]),
        end_axes=np.vstack(cols["ea"]),
        home=home,
        retract=retract,
    )


#: family name -> generator(n, seed); ``corpus`` needs the planner's stroke sets (below)
GENERATORS = {
    "uniform": uniform,
    "clustered": clustered,
    "rasters": rasters,
    "multiscale": multiscale,
}
FAMILIES = (*GENERATORS, "corpus")


def _round(a: np.ndarray, decimals: int = 7) -> list:
    return np.round(np.asarray(a, float), decimals).tolist()


def segment_set_json(ss: SegmentSet) -> dict:
    """The file form: the ``spraystack order`` format (units m, segments with start / end,
    optional home) plus each segment's group, and, where known, lengths, axes and retract.
    Coordinates are rounded to 0.1 µm; the stored file is the instance."""
    segs = []
    for k in range(ss.n):
        d = {"start": _round(ss.starts[k]), "end": _round(ss.ends[k]), "group": int(ss.group[k])}
        if ss.lengths is not None:
            d["length"] = round(float(ss.lengths[k]), 7)
        if ss.start_axes is not None:
            d["start_axis"] = _round(ss.start_axes[k])
            d["end_axis"] = _round(ss.end_axes[k])
        segs.append(d)
    out = {"units": "m", "family": ss.family, "seed": ss.seed, "segments": segs}
    if ss.home is not None:
        out["home"] = _round(ss.home)
    if ss.matrix is not None:
        out["cost"] = {"kind": "matrix", "matrix": np.round(ss.matrix, 9).tolist()}
    elif ss.start_axes is not None:
        out["cost"] = {"kind": "air_move", "retract_m": ss.retract}
    return out


def load_segment_set(path: str | Path) -> SegmentSet:
    """Read a file written from :func:`segment_set_json`, or any ``spraystack order``
    instance (units, segments with start / end, optional home; e.g. the multi-patch files
    of :mod:`stack.ttoi.instances`, whose ``patch`` is read as the group)."""
    from stack.ttoi.instances import UNITS

    path = Path(path)
    try:
        d = json.loads(path.read_text())
        scale = UNITS[d["units"]]
        segs = d["segments"]
        arr = lambda key, s=1.0: np.array([x[key] for x in segs], float) * s  # noqa: E731
        axes = "start_axis" in segs[0]
        gen = d.get("generator", {})
        return SegmentSet(
            d.get("family", gen.get("name", path.stem)),
            int(d.get("seed", gen.get("seed", 0))),
            arr("start", scale),
            arr("end", scale),
            np.array([x.get("group", x.get("patch", 0)) for x in segs], np.int64),
            lengths=arr("length", scale) if "length" in segs[0] else None,
            start_axes=arr("start_axis") if axes else None,
            end_axes=arr("end_axis") if axes else None,
            home=None if d.get("home") is None else np.array(d["home"], float) * scale,
            retract=float(d.get("cost", {}).get("retract_m", 0.05)),
            matrix=np.array(d["cost"]["matrix"], float) if "matrix" in d.get("cost", {}) else None,
        )
    except (OSError, ValueError, KeyError, IndexError, TypeError, AttributeError) as exc:
        raise ConfigError(f"{path}: not a TTOI benchmark instance ({exc})") from exc
