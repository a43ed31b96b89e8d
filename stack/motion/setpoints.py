"""Paint and air set-points of a program: what the paint supply is told for the planned film.

The deposition model stands for the gun sprayed at one paint flow and one pair of air
settings (a stripe test is made at them); the planned speeds and overlaps assume them. The
gun spec in robot.yaml declares them, and the plan records them in the trajectory file
(``planning.paint_setpoints``), so the valve driver commands exactly what the film was
planned for, before the first open and whenever a stroke's planned flow changes::

    gun:
      flow_ml_min: 200          # paint flow the film was planned at ...
      full_flow_ml_min: 400     # ... and the supply's full flow (100 % set-point); or
      # flow_fraction: 0.5      # the flow as a fraction of full flow directly
      atomising_air: 0.6        # fraction of full atomising air
      fan_air: 0.5              # fraction of full fan (shaping) air

Fractions are what the PLC contract takes (docs/plc.md: 0...1 of full scale). A gun that
declares none has no set-points (a simulated valve does not need them; a PLC valve refuses
to open at 0 % flow).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from stack.errors import ConfigError


@dataclass(frozen=True)
class PaintSetpoints:
    """Fractions of full scale (None: not declared); ``stroke_flow``: strokes whose planned
    flow differs from ``flow`` (stroke index -> fraction)."""

    flow: float | None = None
    atomising_air: float | None = None
    fan_air: float | None = None
    flow_ml_min: float | None = None  # the same flow in ml/min, where the gun gives it
    stroke_flow: dict[int, float] = field(default_factory=dict)

    @property
    def empty(self) -> bool:
        return self.flow is None and self.atomising_air is None and self.fan_air is None

    def flow_for(self, stroke: int | None) -> float | None:
        """The planned paint flow of ``stroke``."""
        return self.stroke_flow.get(stroke, self.flow) if stroke is not None else self.flow

    def to_dict(self) -> dict:
        return {
            "flow": self.flow,
            "flow_ml_min": self.flow_ml_min,
            "atomising_air": self.atomising_air,
            "fan_air": self.fan_air,
            "stroke_flow": {str(k): v for k, v in sorted(self.stroke_flow.items())},
        }

    @classmethod
    def of(cls, data: dict | None) -> PaintSetpoints:
        """From a trajectory file's ``planning.paint_setpoints`` (absent: none)."""
        if not isinstance(data, dict):
            return cls()

        def num(key):
            v = data.get(key)
            return None if v is None else float(v)

        return cls(
            flow=num("flow"),
            atomising_air=num("atomising_air"),
            fan_air=num("fan_air"),
            flow_ml_min=num("flow_ml_min"),
            stroke_flow={int(k): float(v) for k, v in (data.get("stroke_flow") or {}).items()},
        )


def paint_setpoints(gun, where: str = "robot.yaml gun") -> PaintSetpoints:
    """The set-points the gun spec declares for the planned film (ConfigError naming the
    key for a value that is not a fraction, or a flow in ml/min without the full flow)."""

    def fraction(key: str, value) -> float | None:
        if value is None:
            return None
        if not (math.isfinite(value) and 0.0 <= value <= 1.0):
            raise ConfigError(f"{where}.{key}: {value:g} is not a fraction of full scale (0-1)")
        return float(value)

    ml = getattr(gun, "flow_ml_min", None)
    full = getattr(gun, "full_flow_ml_min", None)
    flow = fraction("flow_fraction", getattr(gun, "flow_fraction", None))
    if ml is not None:
        if flow is not None:
            raise ConfigError(f"{where}: give flow_ml_min or flow_fraction, not both")
        if full is None or not full > 0:
            raise ConfigError(
                f"{where}.flow_ml_min needs full_flow_ml_min (the supply's flow at 100 %)"
            )
        if not 0 <= ml <= full:
            raise ConfigError(f"{where}.flow_ml_min: {ml:g} is outside 0-{full:g} ml/min")
        flow = ml / full
    elif flow is not None and full is not None:
        ml = flow * full
    return PaintSetpoints(
        flow=flow,
        atomising_air=fraction("atomising_air", getattr(gun, "atomising_air", None)),
        fan_air=fraction("fan_air", getattr(gun, "fan_air", None)),
        flow_ml_min=ml,
    )
