"""Raster strokes and gun poses on patches (reference §1 and §4).

Data types shared downstream (TTOI, kinematics, timing) live here because the
raster is where they are born. Units: metres, seconds, radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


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
