"""Air-move cost in robot seconds: joint travel against velocity and acceleration limits.

An air move between two stroke ends is priced by the time the arm needs to move between
the joint configurations at those ends, each joint on its own rest-to-rest bang-coast-bang
(trapezoidal) profile and the slowest joint deciding:

    t_j(d) = 2 sqrt(d / a_j)           if d <= v_j^2 / a_j   (never reaches v_j)
           = d / v_j + v_j / a_j       otherwise,            d = |q1_j - q0_j|
    t(q0, q1) = max_j t_j

That is the lower envelope of what the timing stage (TOPP-RA) needs for the same move, so
it ranks moves the way the robot does - a short TCP hop that swings the wrist through
180 degrees costs more than a long straight reach.  The model knows nothing of the robot
beyond the arrays it is given; the caller solves IK at the stroke ends.
"""

from __future__ import annotations

import numpy as np

from stack.errors import ConfigError


def trapezoid_time(distance: np.ndarray, vmax: np.ndarray, amax: np.ndarray) -> np.ndarray:
    """Rest-to-rest time (s) of each joint distance (rad, ..., J) under its limits (J,)."""
    d = np.abs(np.asarray(distance, float))
    v, a = np.asarray(vmax, float), np.asarray(amax, float)
    short = d <= v * v / a
    return np.where(short, 2.0 * np.sqrt(d / a), d / v + v / a)


def move_time(q0: np.ndarray, q1: np.ndarray, vmax, amax) -> np.ndarray:
    """Move time (s) from q0 to q1 (..., J): the slowest joint's trapezoid time."""
    return trapezoid_time(np.asarray(q1, float) - np.asarray(q0, float), vmax, amax).max(-1)


class RobotTimeCost:
    """Transition cost = estimated robot move time (s) between the vertices' joint configs.

    ``q[i]`` (M, J) is the joint configuration at end vertex i of the instance (for
    :func:`stack.ttoi.stroke_instance`: 2k = start of stroke k, 2k+1 = its end, then home);
    ``vmax`` / ``amax`` (J,) the joint velocity (rad/s) and acceleration (rad/s²) limits.
    ``matrix`` ignores the points and axes it is passed, except to check the vertex count.
    """

    def __init__(self, q, vmax, amax):
        self.q = np.asarray(q, float)
        self.vmax = np.asarray(vmax, float)
        self.amax = np.asarray(amax, float)
        J = self.q.shape[-1] if self.q.ndim == 2 else -1
        if self.q.ndim != 2 or self.vmax.shape != (J,) or self.amax.shape != (J,):
            raise ConfigError(
                f"robot-time cost: joint configs must be (M, J) and limits (J,), got "
                f"{self.q.shape}, {self.vmax.shape}, {self.amax.shape}"
            )
        if not np.all(np.isfinite(self.q)):
            raise ConfigError("robot-time cost: joint configurations must be finite")
        if np.any(~(self.vmax > 0)) or np.any(~(self.amax > 0)):
            raise ConfigError("robot-time cost: joint velocity and acceleration limits must be > 0")

    def matrix(self, points: np.ndarray, axes: np.ndarray | None = None) -> np.ndarray:
        if len(points) != len(self.q):
            raise ConfigError(
                f"robot-time cost has {len(self.q)} joint configs for {len(points)} vertices"
            )
        M = len(self.q)
        C = np.empty((M, M))
        for i in range(M):  # row by row: (M, J) at a time keeps memory at O(M J)
            C[i] = move_time(self.q[i], self.q, self.vmax, self.amax)
        return 0.5 * (C + C.T)
