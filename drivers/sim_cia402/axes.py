"""What the simulated drives move: each its own follower (a velocity- and acceleration-limited
servo with a first-order lag), or together the cell's simulated arm (a
:class:`stack.hal.simulated.PlantAxes`), counts <-> radians through each joint's scaling."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class JointScale:
    """A joint on its drive: ``counts = zero_counts + sign * q * counts_per_rev *
    gear_ratio / 2 pi`` (the drive's encoder and gearbox, as its parameters hold them)."""

    name: str
    node_id: int
    counts_per_rev: int
    gear_ratio: float
    sign: int = 1
    zero_counts: int = 0

    @property
    def counts_per_rad(self) -> float:
        return self.counts_per_rev * self.gear_ratio / (2 * math.pi)

    def counts(self, q: float) -> float:
        return self.zero_counts + self.sign * q * self.counts_per_rad

    def radians(self, counts: float) -> float:
        return (counts - self.zero_counts) * self.sign / self.counts_per_rad


class FollowerAxis:
    """A servo of its own: each SYNC it moves for one interpolation period towards the
    previous period's demand, within the drive's velocity and acceleration limits, through
    a first-order lag ``lag_s``; unpowered it stands (brake)."""

    def __init__(self, position: float = 0.0, lag_s: float = 0.0):
        self.position = float(position)
        self.velocity = 0.0
        self.lag_s = lag_s
        self._demand = self.position
        self._powered = False

    def on_sync(self, period_s: float, max_velocity: float, max_acceleration: float) -> None:
        if not self._powered:
            self.velocity = 0.0
            return
        alpha = 1.0 if self.lag_s <= 0 else 1.0 - math.exp(-period_s / self.lag_s)
        v = alpha * (self._demand - self.position) / period_s
        dv = max_acceleration * period_s
        v = min(max(v, self.velocity - dv), self.velocity + dv)
        v = min(max(v, -max_velocity), max_velocity)
        self.position += v * period_s
        self.velocity = v

    def sample(self) -> tuple[float, float]:
        return self.position, self.velocity

    def command(self, demand: float, velocity: float, powered: bool) -> None:
        self._demand, self._powered = demand, powered


class PlantJoints:
    """The drives' joints on the cell's simulated arm. Each drive's demand and power land in
    one set of arrays; :meth:`flush` hands them to the plant once per SYNC (and when a
    drive's power changed between SYNCs), so the arm moves as one."""

    def __init__(self, plant, scales: list[JointScale]):
        self.plant = plant
        names = list(plant.joint_names)
        self.index = [names.index(s.name) for s in scales]
        self.scales = scales
        self._q: np.ndarray | None = None  # read from the plant when first needed
        self._v = np.zeros(len(names))
        self._powered = np.zeros(len(names), bool)
        self._power_changed = False
        self._at: tuple[np.ndarray, np.ndarray] | None = None  # the plant's state, this frame

    def axis(self, k: int) -> _PlantAxis:
        return _PlantAxis(self, k)

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """The arm's positions and velocities (rad, rad/s), read once per frame the drives
        handle (the plant does not move within one)."""
        if self._at is None:
            self._at = (
                np.array(self.plant.positions(), float),
                np.array(self.plant.velocities(), float),
            )
        return self._at

    def _command(self, k: int, demand: float, velocity: float, powered: bool) -> None:
        i, s = self.index[k], self.scales[k]
        if self._q is None:
            self._q = self.state()[0].copy()
        self._q[i] = s.radians(demand)
        self._v[i] = velocity * s.sign / s.counts_per_rad
        if bool(self._powered[i]) != powered:
            self._powered[i] = powered
            self._power_changed = True

    def flush(self, at_sync: bool) -> None:
        """After a frame: this SYNC's targets to the plant, or a power change."""
        self._at = None
        if self._q is None or not (at_sync or self._power_changed):
            return
        self._power_changed = False
        self.plant.command(self._q.copy(), self._v.copy(), self._powered.copy(), at_sync=at_sync)


class _PlantAxis:
    def __init__(self, group: PlantJoints, k: int):
        self._g, self._k = group, k
        self._i, self._s = group.index[k], group.scales[k]

    def on_sync(self, period_s, max_velocity, max_acceleration) -> None:
        return None  # the plant moves in its own steps

    def sample(self) -> tuple[float, float]:
        s = self._s
        q, v = self._g.state()
        return s.counts(q[self._i]), s.sign * v[self._i] * s.counts_per_rad

    def command(self, demand: float, velocity: float, powered: bool) -> None:
        self._g._command(self._k, demand, velocity, powered)
