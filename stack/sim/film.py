"""Paint film accumulated on the workpiece from the simulated gun.

The simulated cell hands in one sample per control cycle: the TCP position and spray axis
from forward kinematics of the *simulated* plant state, the simulated time, and whether the
simulated valve reports paint flowing. Every ``chunk_s`` of simulated time the samples are
turned into a :class:`stack.surface.coating.SprayProgram` and the film they lay is added with
:func:`stack.surface.coating.predict_thickness`. The last sample of a chunk is kept as the first of
the next, so no time slice is lost or counted twice at a chunk boundary.
"""

from __future__ import annotations

import math

import numpy as np

from stack.deposition.models import DepositionModel
from stack.surface.coating import (
    CELL_RADII,
    MAX_STEP_M,
    PointCells,
    SprayProgram,
    cone_tangent,
    predict_thickness,
)


class FilmAccumulator:
    """Film (µm) at fixed surface points, accumulated chunk by chunk."""

    def __init__(
        self,
        model: DepositionModel,
        points: np.ndarray,
        normals: np.ndarray,
        mesh=None,
        chunk_s: float = 0.5,
    ):
        self.model = model
        self.points = np.asarray(points, float).reshape(-1, 3)
        self.normals = np.asarray(normals, float).reshape(-1, 3)
        if self.points.shape != self.normals.shape:
            raise ValueError("film points and normals must have the same shape (N, 3)")
        self.mesh = mesh
        self.chunk_s = float(chunk_s)
        self.film_um = np.zeros(len(self.points))
        self._cells = (
            PointCells(self.points, CELL_RADII * max(model.extent_m), self.normals)
            if len(self.points)
            else None
        )
        if mesh is not None:  # build the ray-cast BVH now, not inside a control cycle
            mesh.ray.intersects_location(
                mesh.bounds[:1] - 1.0, np.array([[0.0, 0.0, -1.0]]), multiple_hits=False
            )
        self.spray_time_s = 0.0
        self._t: list[float] = []
        self._p: list[np.ndarray] = []
        self._a: list[np.ndarray] = []
        self._v: list[bool] = []

    def add(self, t: float, position: np.ndarray, axis: np.ndarray, valve_open: bool) -> None:
        """One gun sample; the valve state holds until the next sample."""
        self._t.append(float(t))
        self._p.append(np.asarray(position, float))
        self._a.append(np.asarray(axis, float))
        self._v.append(bool(valve_open))
        if self._t[-1] - self._t[0] >= self.chunk_s:
            self.flush()

    def flush(self) -> None:
        """Deposit the pending samples (keeps the last one to continue from)."""
        if len(self._t) >= 2 and any(self._v[:-1]):
            keep = self._decimate()
            program = SprayProgram.from_samples(
                np.array(self._p)[keep],
                np.array(self._a)[keep],
                np.array(self._t)[keep],
                np.array(self._v)[keep],
            )
            self.spray_time_s += program.spray_time_s
            near = self._points_in_reach(program)
            if len(near):
                self.film_um[near] += predict_thickness(
                    self.model, program, self.points[near], self.normals[near], self.mesh
                )
        if self._t:
            self._t, self._p, self._a, self._v = (
                self._t[-1:],
                self._p[-1:],
                self._a[-1:],
                self._v[-1:],
            )

    def _decimate(self, max_angle_rad: float = 0.035) -> np.ndarray:
        """Indices of the samples to keep: consecutive kept samples at most ``MAX_STEP_M``
        apart (the step ``predict_thickness`` resamples to anyway) and 2 deg of axis
        turn, every valve change kept on both sides, so the film is the same at a fraction
        of the cost (a 4 ms cycle moves the gun < 1 mm at paint speed)."""
        p, a, v = np.array(self._p), np.array(self._a), self._v
        keep = [0]
        for i in range(1, len(p) - 1):
            k = keep[-1]
            if (
                v[i] != v[i - 1]
                or v[i + 1] != v[i]
                or np.linalg.norm(p[i + 1] - p[k]) > MAX_STEP_M
                or float(a[i + 1] @ a[k]) < math.cos(max_angle_rad)
            ):
                keep.append(i)
        keep.append(len(p) - 1)
        return np.array(keep)

    def _points_in_reach(self, program: SprayProgram) -> np.ndarray:
        """Indices of the film points the chunk can reach (keeps a chunk's cost small and
        independent of the size of the part)."""
        if self._cells is None:
            return np.zeros(0, dtype=int)
        guns, axes, _, _ = program.sub_samples()
        return self._cells.reached(guns, axes, cone_tangent(self.model))
