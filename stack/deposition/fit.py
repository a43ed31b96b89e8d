"""Fit a deposition model to a flat-plate stripe test.

A paint shop sprays one straight stripe at a known speed (and standoff) over a flat test
panel and measures the dry film across it. The profile is q(x) = J(x − x₀)/v, so the
across-stroke shape of the footprint and its strength are observable; the along-stroke
shape is not (it is integrated out), and for the elliptical model the along radius and
exponent are held at their given values while the peak absorbs their product.

CSV format: a header ``offset_mm,thickness_um`` then one row per measurement; lines
starting with ``#`` are comments.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from stack.deposition.models import (
    BetaModel,
    DepositionModel,
    EllipticalBetaModel,
    GaussianModel,
    ParabolicModel,
    model_from_name,
)
from stack.errors import ConfigError
from stack.io import read_text

MM = 1e-3


@dataclass(frozen=True)
class StripeMeasurement:
    """Film thickness measured across one stripe (SI offsets, µm thickness)."""

    offsets_m: np.ndarray
    thickness_um: np.ndarray
    speed_m_s: float
    standoff_m: float
    source: str = ""


def read_stripe_csv(path: str | Path, speed_m_s: float, standoff_m: float = 0.1):
    """Load ``offset_mm,thickness_um`` rows; one-line ConfigError naming file and line."""
    path = Path(path)
    if not (np.isfinite(speed_m_s) and speed_m_s > 0):
        raise ConfigError(f"stripe speed must be > 0, got {speed_m_s * 1e3:g} mm/s")
    if not (np.isfinite(standoff_m) and standoff_m > 0):
        raise ConfigError(f"stripe standoff must be > 0, got {standoff_m * 1e3:g} mm")
    text = read_text(path, "stripe file")
    rows = [
        (number, line)
        for number, line in enumerate(text.splitlines(), start=1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not rows:
        raise ConfigError(f"{path}: stripe file is empty")
    header_line, header = rows[0]
    names = [c.strip() for c in next(csv.reader([header]))]
    if names != ["offset_mm", "thickness_um"]:
        raise ConfigError(
            f"{path}:{header_line}: header must be 'offset_mm,thickness_um', got {header.strip()!r}"
        )
    offsets, thickness = [], []
    for number, line in rows[1:]:
        cells = next(csv.reader([line]))
        if len(cells) != 2:
            raise ConfigError(f"{path}:{number}: expected 2 columns, got {len(cells)}")
        try:
            x, q = float(cells[0]), float(cells[1])
        except ValueError:
            raise ConfigError(f"{path}:{number}: not a number in {line.strip()!r}") from None
        if not (math.isfinite(x) and math.isfinite(q)):
            raise ConfigError(f"{path}:{number}: non-finite value in {line.strip()!r}")
        if q < 0:
            raise ConfigError(f"{path}:{number}: negative thickness {q} µm")
        offsets.append(x * MM)
        thickness.append(q)
    if len(offsets) < 8:
        raise ConfigError(f"{path}: need at least 8 measurements, got {len(offsets)}")
    offsets_m = np.asarray(offsets)
    if len(np.unique(offsets_m)) != len(offsets_m):
        raise ConfigError(f"{path}: duplicate offsets")
    order = np.argsort(offsets_m)
    return StripeMeasurement(
        offsets_m[order], np.asarray(thickness)[order], speed_m_s, standoff_m, str(path)
    )


@dataclass(frozen=True)
class StripeFit:
    """A fitted model with its residuals against the measured stripe."""

    model: DepositionModel
    centre_offset_m: float
    residuals_um: np.ndarray
    rms_residual_um: float
    max_abs_residual_um: float
    measurement: StripeMeasurement

    def to_json(self) -> dict:
        return {
            "model": self.model.name,
            "params": {k: float(v) for k, v in self.model.params().items()},
            "centre_offset_mm": self.centre_offset_m / MM,
            "rms_residual_um": self.rms_residual_um,
            "max_abs_residual_um": self.max_abs_residual_um,
            "points": int(self.residuals_um.size),
        }


def _family(name: str, start: DepositionModel):
    """(param names, initial values, lower, upper, builder) for the fitted family."""
    if isinstance(start, ParabolicModel):
        keys = ["radius_m", "peak_rate_um_s"]
        lower, upper = [1e-3, 1e-3], [1.0, 1e6]
    elif isinstance(start, BetaModel):
        keys = ["radius_m", "peak_rate_um_s", "beta"]
        lower, upper = [1e-3, 1e-3, 1.0], [1.0, 1e6, 30.0]
    elif isinstance(start, GaussianModel):
        keys = ["sigma_m", "peak_rate_um_s"]
        lower, upper = [1e-4, 1e-3], [0.5, 1e6]
    elif isinstance(start, EllipticalBetaModel):
        keys = ["across_radius_m", "peak_rate_um_s", "beta_across"]
        lower, upper = [1e-3, 1e-3, 1.0], [1.0, 1e6, 30.0]
    else:
        raise ConfigError(f"no stripe fit for model {name!r}")
    return keys, lower, upper


def fit_stripe(measurement: StripeMeasurement, model_name: str = "beta") -> StripeFit:
    """Least-squares fit of ``model_name`` (and the stripe's lateral centre) to a stripe."""
    x, q, v = measurement.offsets_m, measurement.thickness_um, measurement.speed_m_s
    if q.max() <= 0:
        raise ConfigError(f"{measurement.source}: stripe has no paint (all thickness 0)")
    weights = q / q.sum()
    centre0 = float(weights @ x)
    spread = math.sqrt(float(weights @ (x - centre0) ** 2))
    # For a beta-like profile the std of J is about R/√(2β+2); start from a parabola.
    radius0 = max(spread * math.sqrt(6.0), 1e-3)
    start = model_from_name(model_name, radius0)
    keys, lower, upper = _family(model_name, start)
    # Match peak height at the start so the optimiser begins in the right decade.
    scale = q.max() / max(float(start.stripe_um(np.array([0.0]), v)[0]), 1e-12)
    start = start.with_params(peak_rate_um_s=start.peak_rate_um_s * scale)
    p0 = np.array([getattr(start, k) for k in keys] + [centre0])
    lo = np.array(lower + [x.min()])
    hi = np.array(upper + [x.max()])
    p0 = np.clip(p0, lo + 1e-12, hi - 1e-12)
    span = np.maximum(np.abs(p0), 1e-3)

    def build(p: np.ndarray) -> DepositionModel:
        return start.with_params(
            **{k: float(val) for k, val in zip(keys, p[:-1], strict=True)},
            standoff_m=measurement.standoff_m,
        )

    def residual(p: np.ndarray) -> np.ndarray:
        return build(p).stripe_um(x - p[-1], v) - q

    sol = least_squares(residual, p0, bounds=(lo, hi), x_scale=span, method="trf")
    if not sol.success:
        raise ConfigError(f"{measurement.source}: stripe fit did not converge ({sol.message})")
    res = residual(sol.x)
    return StripeFit(
        model=build(sol.x),
        centre_offset_m=float(sol.x[-1]),
        residuals_um=res,
        rms_residual_um=float(np.sqrt(np.mean(res**2))),
        max_abs_residual_um=float(np.abs(res).max()),
        measurement=measurement,
    )
