"""From an ordered tour to the gun program: strokes joined by air moves (a GunPath)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from stack.errors import ConfigError
from stack.surface.raster import GunPath, Stroke
from stack.ttoi.costs import AirMoveCost
from stack.ttoi.graph import Tour, Visit, raster_variant, zigzag


def _slerp(u: np.ndarray, v: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Unit vectors from u to v at fractions t (great-circle; any arc if antiparallel)."""
    u = u / np.linalg.norm(u)
    v = v / np.linalg.norm(v)
    c = float(np.clip(u @ v, -1.0, 1.0))
    if c > 1 - 1e-12:
        return np.repeat(u[None], len(t), axis=0)
    w = v - c * u
    if np.linalg.norm(w) < 1e-9:  # antiparallel: rotate about any perpendicular
        w = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
    w /= np.linalg.norm(w)
    th = np.arccos(c) * np.asarray(t)[:, None]
    return np.cos(th) * u + np.sin(th) * w


def sample_polyline(poly: np.ndarray, step: float) -> np.ndarray:
    """Points along ``poly`` at spacing <= step, keeping its corners; excludes both ends."""
    out = []
    for p0, p1 in zip(poly[:-1], poly[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(p1 - p0) / step - 1e-9)))
        f = np.arange(1, n + 1) / n
        out.append(p0 + f[:, None] * (p1 - p0))
    pts = np.vstack(out) if out else np.empty((0, 3))
    return pts[:-1]


def gun_path(
    strokes: Sequence[Stroke],
    tour: Tour,
    *,
    retract: float = 0.05,
    step: float = 0.01,
    cost=None,
    obstacle=None,
    home: Sequence[float] | None = None,
) -> GunPath:
    """Strokes in tour order, joined by air moves sampled every ``step`` metres.

    Air move = retract along -axis by ``retract``, move (around ``obstacle`` if given),
    approach; its poses have stroke_id -1, valve off, speed nan, and axes turning
    smoothly (slerp by arc length) from the exit axis to the next entry axis.  ``cost``
    may be any transition cost with a ``polyline(p0, ax0, p1, ax1)`` method (default
    :class:`AirMoveCost` (retract, obstacle)).  With ``home`` the path starts and ends
    there; without it the path ends after the last stroke (the tour's closing move is
    not flown).  ``stroke_id`` indexes the given ``strokes`` list, which is stored as is.
    """
    if not (np.isfinite(step) and step > 0):
        raise ConfigError(f"sampling step must be > 0 m, got {step}")
    segs = sorted(v.segment for v in tour.visits)
    if segs != list(range(len(strokes))):
        raise ConfigError("tour must visit every stroke exactly once")
    mover = cost if cost is not None and hasattr(cost, "polyline") else None
    mover = mover or AirMoveCost(retract=retract, obstacle=obstacle)
    P, A, S, Vo, Sp = [], [], [], [], []

    def air(p0, ax0, p1, ax1):
        nan = np.full(3, np.nan)
        poly = mover.polyline(p0, nan if ax0 is None else ax0, p1, nan if ax1 is None else ax1)
        a0 = ax1 if ax0 is None else ax0
        a1 = ax0 if ax1 is None else ax1
        pts = sample_polyline(poly, step)
        if len(pts) == 0:
            return
        seg = np.linalg.norm(np.diff(np.vstack([poly[:1], pts, poly[-1:]]), axis=0), axis=1)
        s = np.cumsum(seg)[:-1] / max(seg.sum(), 1e-12)
        P.append(pts)
        A.append(_slerp(a0, a1, s))
        S.append(np.full(len(pts), -1))
        Vo.append(np.zeros(len(pts), bool))
        Sp.append(np.full(len(pts), np.nan))

    prev = None  # (point, axis)
    if home is not None:
        h = np.asarray(home, float)
        P.append(h[None])
        first = strokes[tour.visits[0].segment]
        A.append((first.axes[-1] if tour.visits[0].reversed else first.axes[0])[None])
        S.append(np.array([-1]))
        Vo.append(np.array([False]))
        Sp.append(np.array([np.nan]))
        prev = (h, None)
    for v in tour.visits:
        s = strokes[v.segment].reversed() if v.reversed else strokes[v.segment]
        if prev is not None:
            air(prev[0], prev[1], s.points[0], s.axes[0])
        P.append(s.points)
        A.append(s.axes)
        S.append(np.full(len(s.points), v.segment))
        Vo.append(np.asarray(s.valve_on, bool))
        Sp.append(np.asarray(s.speed_m_s, float))
        prev = (s.points[-1], s.axes[-1])
    if home is not None:
        h = np.asarray(home, float)
        air(prev[0], prev[1], h, None)
        P.append(h[None])
        A.append(prev[1][None])
        S.append(np.array([-1]))
        Vo.append(np.array([False]))
        Sp.append(np.array([np.nan]))
    return GunPath(
        np.vstack(P),
        np.vstack(A),
        np.concatenate(S).astype(np.int64),
        np.concatenate(Vo),
        np.concatenate(Sp),
        list(strokes),
    )


def raster_run(strokes: Sequence[Stroke], variant: int) -> list[tuple[int, bool]]:
    """(stroke index, flipped) of a patch raster run in ``variant`` (see graph.zigzag)."""
    idx = list(range(len(strokes)))
    tagged = [s for s in strokes]
    zz = zigzag(tagged)
    flips = [zz[i] is not tagged[i] for i in idx]
    base = list(zip(idx, flips, strict=True))
    if variant & 2:
        base = [(i, not f) for i, f in base]
    if variant & 1:
        base = [(i, not f) for i, f in base[::-1]]
    return base


def expand_patch_tour(rasters: Sequence[Sequence[Stroke]], tour: Tour) -> tuple[list[Stroke], Tour]:
    """A patch-level tour as a stroke-level one: (flat list of the input strokes, Tour).

    The flat list holds the original Stroke objects in run order; the returned tour
    visits them in that order with ``reversed`` set where a stroke is run backwards.
    Lengths are carried over (segment_length = stroke lengths, the raster links count
    as transitions).
    """
    flat: list[Stroke] = []
    visits: list[Visit] = []
    for v in tour.visits:
        r = rasters[v.segment]
        for i, flipped in raster_run(r, v.variant):
            visits.append(Visit(len(flat), flipped))
            flat.append(r[i])
    seg_len = float(sum(s.length_m for s in flat))
    trans = tour.total_length - seg_len
    stroke_tour = Tour(
        tuple(visits),
        trans,
        seg_len,
        tour.method,
        tour.seconds,
        tour.history,
        tour.stopped_by,
        tour.iterations,
    )
    return flat, stroke_tour


__all__ = ["expand_patch_tour", "gun_path", "raster_run", "raster_variant", "sample_polyline"]
