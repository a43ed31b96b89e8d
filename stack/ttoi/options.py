"""``planner.ttoi:`` of the cell scenario: how the strokes are ordered into one tour."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from stack.options import MM, Options


class TTOIOptions(Options):
    method: Literal["ils", "aco", "paper-aco", "exact", "greedy", "ga", "index", "lkh"] = "ils"
    # robot_time: also order by estimated robot move time (IK at the stroke ends, joint
    # trapezoids) and keep whichever order times shorter; distance: TCP air-move length only
    cost: Literal["distance", "robot_time"] = "robot_time"
    granularity: Literal["stroke", "patch"] = "stroke"
    seed: int = 0
    # the search budget: same seed + iterations = same tour on any machine (None: solver
    # default); time_limit_s is only a safety cap (None: 10 s + 10 ms per segment, <= 120 s)
    iterations: int | None = Field(None, ge=1)
    time_limit_s: float | None = Field(None, gt=0)
    retract_mm: float = Field(50.0, ge=0)
    avoid_part: bool = True
    start_at_home: bool = True

    @property
    def retract_m(self) -> float:
        return self.retract_mm * MM
