"""``paint:`` of the cell scenario: the deposition model, the film target and a stripe fit."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from stack.options import MM, ConfigPath, Options


class StripeOptions(Options):
    """A flat-plate stripe test to fit the model to (``offset_mm,thickness_um`` CSV)."""

    file: ConfigPath
    speed_mm_s: float = Field(gt=0)
    standoff_mm: float = Field(100.0, gt=0)

    @property
    def speed_m_s(self) -> float:
        return self.speed_mm_s * MM

    @property
    def standoff_m(self) -> float:
        return self.standoff_mm * MM


class PaintOptions(Options):
    model: Literal["parabolic", "beta", "gaussian", "elliptical"] = "parabolic"
    radius_mm: float = Field(60.0, gt=0)
    target_um: float = Field(50.0, gt=0)
    tolerance_um: float = Field(10.0, gt=0)
    params: dict[str, float] = {}
    stripe: StripeOptions | None = None

    @property
    def radius_m(self) -> float:
        return self.radius_mm * MM
