"""Seeded multi-patch stroke instances: many raster patches placed and turned at random.

A real multi-surface part (a car body) gives the ordering problem this shape: patches of a
few dozen parallel strokes each, at different places and orientations.  On a single
raster greedy is already near-optimal; here the order between patches and the corner a
patch is entered at decide the tour, which is what the benchmark must measure.

The instances are plain start/end arrays (metres), written in the ``spraystack order``
JSON format by :func:`instance_json`, so the CLI and the benchmark read the same file.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: car-sized volume the patch centres are drawn in (m)
#: the length units of a tour-instance file (`spraystack order`), in metres
UNITS = {"mm": 1e-3, "m": 1.0, "in": 0.0254}
CAR_VOLUME_M = (4.5, 1.8, 1.4)


@dataclass(frozen=True)
class MultiPatch:
    """Strokes of a generated instance: ``starts[k]`` / ``ends[k]`` (m), ``patch[k]``."""

    starts: np.ndarray
    ends: np.ndarray
    patch: np.ndarray
    seed: int

    @property
    def n(self) -> int:
        return int(len(self.starts))


def _rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation matrix (QR of a Gaussian matrix, sign-fixed)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def patch_sizes(n_strokes: int, rng: np.random.Generator, lo: int = 5, hi: int = 40) -> list[int]:
    """Stroke counts per patch, each in [lo, hi], summing to ``n_strokes``."""
    if n_strokes < lo:
        return [n_strokes]
    sizes: list[int] = []
    left = n_strokes
    while left > 0:
        k = int(rng.integers(lo, hi + 1))
        if left - k < lo:  # the rest would make a too-small patch: end here
            k = left if left <= hi else left - lo
        sizes.append(k)
        left -= k
    return sizes


def multipatch(
    n_strokes: int,
    seed: int = 0,
    volume: tuple[float, float, float] = CAR_VOLUME_M,
    stroke_length_m: tuple[float, float] = (0.3, 1.0),
    spacing_m: tuple[float, float] = (0.03, 0.07),
) -> MultiPatch:
    """``n_strokes`` strokes in patches of 5-40 parallel strokes (a raster), each patch
    centred uniformly in ``volume`` and turned by a random rotation; within a patch all
    strokes are stored the same way (the solver chooses the direction)."""
    rng = np.random.default_rng(seed)
    starts, ends, patch = [], [], []
    for p, m in enumerate(patch_sizes(n_strokes, rng)):
        length = rng.uniform(*stroke_length_m)
        spacing = rng.uniform(*spacing_m)
        R = _rotation(rng)
        centre = rng.uniform(0.0, 1.0, 3) * np.asarray(volume)
        v = (np.arange(m) - 0.5 * (m - 1)) * spacing
        local_s = np.stack([np.full(m, -0.5 * length), v, np.zeros(m)], axis=1)
        local_e = np.stack([np.full(m, 0.5 * length), v, np.zeros(m)], axis=1)
        starts.append(centre + local_s @ R.T)
        ends.append(centre + local_e @ R.T)
        patch.append(np.full(m, p))
    return MultiPatch(np.vstack(starts), np.vstack(ends), np.concatenate(patch), seed)


def instance_json(inst: MultiPatch, decimals_mm: int = 2) -> dict:
    """The ``spraystack order`` JSON form (millimetres, rounded to ``decimals_mm``)."""

    def mm(a):
        return [round(float(x) * 1e3, decimals_mm) for x in a]

    return {
        "units": "mm",
        "generator": {"name": "multipatch", "strokes": inst.n, "seed": inst.seed},
        "segments": [
            {"start": mm(s), "end": mm(e), "patch": int(p)}
            for s, e, p in zip(inst.starts, inst.ends, inst.patch, strict=True)
        ],
    }
