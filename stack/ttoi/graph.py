"""The TTOI instance model (reference §2): trajectories as edges of G(V, E, ω).

Every trajectory (a stroke, or a whole patch raster) is a *segment*: an edge whose end
vertices are gun positions. The gun runs each segment exactly once, in one of its
*variants*:

* a stroke or a JSON segment has two variants, forward and ``reversed``;
* a patch raster (boustrophedon strokes) may be entered at any of its four corners:
  ``reversed`` runs the raster backwards (last stroke first), ``mirrored`` keeps the
  stroke order but flips every stroke.  The paper fixes the corner, i.e. only offers
  the first two; :func:`patch_instance` offers all four unless ``any_corner=False``.

Variant ``v`` is encoded as ``int(reversed) + 2 * int(mirrored)``.  Flipping bit 0 always
swaps entry and exit and keeps the internal length, which the local searches rely on.

Units are SI (metres) inside; the caller converts at the edge.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from stack.errors import ConfigError

if TYPE_CHECKING:  # pragma: no cover
    from stack.surface.raster import Stroke


class Visit(NamedTuple):
    """One step of a tour: run ``segment`` (its index in the input) in this variant."""

    segment: int
    reversed: bool
    mirrored: bool = False

    @property
    def variant(self) -> int:
        return int(self.reversed) + 2 * int(self.mirrored)


@dataclass(frozen=True)
class Tour:
    """An ordered closed tour over all segments.

    Lengths are in the units of the cost that produced them (metres for the library API,
    the instance's units for the CLI).  ``transition_length`` includes the closing move
    (back to ``home`` if there is one, else from the last exit to the first entry).
    ``history`` is the best-so-far tour length per iteration for iterative solvers.

    ``stopped_by`` says why the solver ended: ``"iterations"`` (its iteration budget),
    ``"stall"`` (that many iterations without improvement), ``"complete"`` (a one-shot
    method, or an instance too small to iterate on) - in these cases the tour depends
    only on the instance, method, options and seed - or ``"time_limit"``: the wall-clock
    safety cap cut the search short, so the tour depends on machine speed and load.
    ``iterations`` is the number of iterations run (None for one-shot methods).
    """

    visits: tuple[Visit, ...]
    transition_length: float
    segment_length: float
    method: str = ""
    seconds: float = 0.0
    history: np.ndarray | None = field(default=None, repr=False, compare=False)
    stopped_by: str = field(default="complete", compare=False)
    iterations: int | None = field(default=None, compare=False)

    @property
    def total_length(self) -> float:
        return self.transition_length + self.segment_length

    @property
    def order(self) -> list[tuple[int, bool]]:
        """``[(segment index, reversed), ...]`` in run order."""
        return [(v.segment, v.reversed) for v in self.visits]

    def __len__(self) -> int:
        return len(self.visits)


@dataclass(frozen=True)
class Instance:
    """A TTOI instance: end vertices, and per segment its variants.

    ``points[i]`` is end vertex i (gun position, m); ``axes[i]`` the unit spray direction
    there (NaN row if unknown, e.g. the home position or a JSON instance).
    ``entry[k, v]`` / ``exit[k, v]`` are vertex indices and ``length[k, v]`` the length
    of segment k run in variant v; columns beyond ``nvariants[k]`` repeat the valid ones
    (``v % nvariants[k]``), so solvers can use a dense ``(n, V)`` table.
    ``home`` is the vertex index of the home position or None.
    """

    points: np.ndarray
    axes: np.ndarray
    entry: np.ndarray
    exit: np.ndarray
    length: np.ndarray
    nvariants: np.ndarray
    home: int | None = None
    segment_of: np.ndarray = field(default=None, repr=False)  # vertex -> segment (-1: home)

    @property
    def n_segments(self) -> int:
        return int(self.entry.shape[0])

    @property
    def n_vertices(self) -> int:
        return int(self.points.shape[0])


def _check_points(arr: np.ndarray, what: str) -> np.ndarray:
    a = np.asarray(arr, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ConfigError(f"{what}: expected (N, 3) coordinates, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ConfigError(f"{what}: coordinates must be finite (found NaN or inf)")
    return a


def _finish(points, axes, entry, exit_, length, nvar, home) -> Instance:
    points = np.asarray(points, float)
    axes = np.asarray(axes, float)
    entry = np.asarray(entry, np.int64)
    exit_ = np.asarray(exit_, np.int64)
    length = np.asarray(length, float)
    nvar = np.asarray(nvar, np.int64)
    if entry.shape[0] == 0:
        raise ConfigError("instance has no segments")
    seg_of = np.full(len(points), -1, np.int64)
    for k in range(entry.shape[0]):
        seg_of[entry[k]] = k
        seg_of[exit_[k]] = k
    home_idx = None
    if home is not None:
        h = _check_points(np.reshape(home, (1, 3)), "home")
        home_idx = len(points)
        points = np.vstack([points, h])
        axes = np.vstack([axes, np.full((1, 3), np.nan)])
        seg_of = np.append(seg_of, -1)
    return Instance(points, axes, entry, exit_, length, nvar, home_idx, seg_of)


def endpoint_instance(
    starts: np.ndarray,
    ends: np.ndarray,
    *,
    lengths: np.ndarray | None = None,
    start_axes: np.ndarray | None = None,
    end_axes: np.ndarray | None = None,
    home: Sequence[float] | None = None,
    min_length: float = 1e-9,
) -> Instance:
    """Instance of two-ended segments (strokes, JSON segments): variants forward/reversed.

    Rejects zero-length and duplicate segments (same end points in either direction),
    which are almost always upstream mistakes.
    """
    s = _check_points(starts, "segment start")
    e = _check_points(ends, "segment end")
    if s.shape != e.shape:
        raise ConfigError("segment starts and ends differ in count")
    n = len(s)
    if n == 0:
        raise ConfigError("instance has no segments")
    chord = np.linalg.norm(e - s, axis=1)
    bad = np.flatnonzero(chord <= min_length)
    if bad.size:
        raise ConfigError(f"segment {int(bad[0])} has zero length (start == end)")
    scale = max(float(np.abs(np.vstack([s, e])).max()), 1.0)
    key = np.round(np.hstack([s, e]) / (scale * 1e-9)).astype(np.int64)
    key_r = np.round(np.hstack([e, s]) / (scale * 1e-9)).astype(np.int64)
    seen: dict[bytes, int] = {}
    for k in range(n):
        for kk in (key[k].tobytes(), key_r[k].tobytes()):
            if kk in seen:
                raise ConfigError(f"segment {k} duplicates segment {seen[kk]}")
        seen[key[k].tobytes()] = k
    L = chord if lengths is None else np.asarray(lengths, float)
    if L.shape != (n,) or not np.all(np.isfinite(L)) or np.any(L < 0):
        raise ConfigError("segment lengths must be n finite non-negative numbers")
    points = np.empty((2 * n, 3))
    points[0::2], points[1::2] = s, e
    axes = np.full((2 * n, 3), np.nan)
    if start_axes is not None:
        axes[0::2] = start_axes
    if end_axes is not None:
        axes[1::2] = end_axes
    a, b = 2 * np.arange(n), 2 * np.arange(n) + 1
    entry = np.stack([a, b, a, b], axis=1)
    exit_ = np.stack([b, a, b, a], axis=1)
    length = np.repeat(L[:, None], 4, axis=1)
    return _finish(points, axes, entry, exit_, length, np.full(n, 2), home)


def stroke_instance(strokes: Sequence[Stroke], *, home: Sequence[float] | None = None) -> Instance:
    """One segment per stroke (stroke granularity); entry/exit are the stroke's end poses."""
    if len(strokes) == 0:
        raise ConfigError("no strokes to order")
    return endpoint_instance(
        np.array([s.points[0] for s in strokes]),
        np.array([s.points[-1] for s in strokes]),
        lengths=np.array([s.length_m for s in strokes]),
        start_axes=np.array([s.axes[0] for s in strokes]),
        end_axes=np.array([s.axes[-1] for s in strokes]),
        home=home,
    )


def zigzag(strokes: Sequence[Stroke]) -> list[Stroke]:
    """The patch raster as run in its base variant: strokes in the given order, each stroke
    after the first flipped if that puts its start nearer the previous stroke's end
    (boustrophedon, whatever direction the raster stage stored them in)."""
    out = [strokes[0]]
    for s in strokes[1:]:
        prev_end = out[-1].points[-1]
        d_keep = np.linalg.norm(s.points[0] - prev_end)
        d_flip = np.linalg.norm(s.points[-1] - prev_end)
        out.append(s.reversed() if d_flip < d_keep else s)
    return out


def raster_variant(strokes: Sequence[Stroke], variant: int) -> list[Stroke]:
    """Strokes of a patch raster (already :func:`zigzag`-ed) as run in ``variant``."""
    seq = list(strokes)
    if variant & 2:  # mirrored: same order, every stroke flipped
        seq = [s.reversed() for s in seq]
    if variant & 1:  # reversed: run the whole raster backwards
        seq = [s.reversed() for s in seq[::-1]]
    return seq


def patch_instance(
    rasters: Sequence[Sequence[Stroke]],
    cost,
    *,
    any_corner: bool = True,
    home: Sequence[float] | None = None,
) -> tuple[Instance, list[list[Stroke]]]:
    """One segment per patch raster (the paper's granularity).

    ``cost`` (a :class:`~stack.ttoi.costs.TransitionCost`) also prices the links between
    consecutive strokes inside a raster, so the internal length of each variant is
    sum(stroke lengths) + sum(links).  Returns the instance and the zig-zagged rasters
    (pass them to :func:`stack.ttoi.expand_patch_tour`).
    """
    from stack.ttoi.costs import cost_matrix  # local: costs imports graph types

    if len(rasters) == 0:
        raise ConfigError("no patch rasters to order")
    zz = []
    for p, r in enumerate(rasters):
        if len(r) == 0:
            raise ConfigError(f"patch raster {p} has no strokes")
        zz.append(zigzag(r))
    points, axes, entry, exit_, length, nvar = [], [], [], [], [], []
    for r in zz:
        base = len(points)
        first, last = r[0], r[-1]
        # corners: c0 start of first, c1 end of first, c2 end of last, c3 start of last
        corners = [first.points[0], first.points[-1], last.points[-1], last.points[0]]
        c_axes = [first.axes[0], first.axes[-1], last.axes[-1], last.axes[0]]
        ends = np.array([p for s in r for p in (s.points[0], s.points[-1])])
        ends_ax = np.array([a for s in r for a in (s.axes[0], s.axes[-1])])
        Cl = cost_matrix(cost, ends, ends_ax)
        strokes_len = sum(s.length_m for s in r)
        k = np.arange(len(r) - 1)
        link = float(Cl[2 * k + 1, 2 * k + 2].sum())  # end of k -> start of k+1
        link_m = float(Cl[2 * k, 2 * k + 3].sum())  # mirrored: start of k -> end of k+1
        if len(r) == 1:  # a single stroke: corners coincide pairwise
            corners, c_axes = corners[:2], c_axes[:2]
            points += corners
            axes += c_axes
            e = [base, base + 1, base, base + 1]
            x = [base + 1, base, base + 1, base]
            entry.append(e)
            exit_.append(x)
            length.append([strokes_len] * 4)
            nvar.append(2)
            continue
        if not any_corner:  # the paper: the patch is entered at c0 or (reversed) at c2
            points += [corners[0], corners[2]]
            axes += [c_axes[0], c_axes[2]]
            entry.append([base, base + 1, base, base + 1])
            exit_.append([base + 1, base, base + 1, base])
            length.append([strokes_len + link] * 4)
            nvar.append(2)
            continue
        points += corners
        axes += c_axes
        c = base + np.arange(4)
        entry.append([c[0], c[2], c[1], c[3]])
        exit_.append([c[2], c[0], c[3], c[1]])
        length.append([strokes_len + link] * 2 + [strokes_len + link_m] * 2)
        nvar.append(4)
    inst = _finish(np.array(points), np.array(axes), entry, exit_, length, nvar, home)
    return inst, zz
