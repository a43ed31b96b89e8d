"""Paint deposition models: how fast film builds up under a stationary spray cone.

Every model answers three questions with the same small interface:

* ``rate_um_s(across_m, along_m)`` - accumulation rate (µm/s) at footprint points, in the
  footprint frame (``across`` perpendicular to the stroke, ``along`` the stroke direction);
* ``extent_m`` - half-widths (across, along) of the footprint, outside which the rate is 0;
* ``stripe_um(offset_m, speed_m_s)`` - film thickness one straight pass at constant speed v
  leaves at lateral offset x: q(x) = J(x)/v with J(x) = ∫ f(x, y) dy along the stroke.

``stripe_integral`` (J, in µm·m/s) is analytic where a closed form exists; the base class
integrates numerically with Gauss-Legendre quadrature (vectorised), which is also how the
analytic forms are checked in the tests.

All models are referred to a reference standoff ``standoff_m`` (the distance at which they
were measured); the coating stage scales them to other standoffs.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, fields, replace

import numpy as np
from scipy.special import beta as beta_fn

from stack.errors import ConfigError

PAPER_RADIUS_M = 0.060
PAPER_STANDOFF_M = 0.100
MM = 1e-3

_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(96)


def paper_peak_rate_um_s(radius_m: float) -> float:
    """Peak rate of the paper's model f(r) = (R² − r²)/15 µm/s with r, R in mm: R_mm²/15."""
    return (radius_m / MM) ** 2 / 15.0


def paper_flow_um_m2_s(radius_m: float) -> float:
    """Film volume rate of the paper's model, ∫∫ f dA = π R⁴/30 (µm·m²/s, R in m)."""
    return paper_peak_rate_um_s(radius_m) * math.pi * radius_m**2 / 2.0


class DepositionModel(ABC):
    """Accumulation rate of a spray footprint held still over a flat plate."""

    name: str = "abstract"
    standoff_m: float = PAPER_STANDOFF_M

    @abstractmethod
    def rate_um_s(self, across_m: np.ndarray, along_m: np.ndarray) -> np.ndarray:
        """Accumulation rate (µm/s) at footprint points; 0 outside the footprint."""

    @property
    @abstractmethod
    def extent_m(self) -> tuple[float, float]:
        """Half-widths (across, along) of the footprint in metres."""

    @property
    def across_extent_m(self) -> float:
        """Half-width of the footprint across the stroke: the R of the overlap search."""
        return self.extent_m[0]

    def stripe_integral(self, offset_m: np.ndarray) -> np.ndarray:
        """J(x) = ∫ f(x, y) dy (µm·m/s); numerical Gauss-Legendre fallback."""
        x = np.asarray(offset_m, dtype=float)
        half_along = self.extent_m[1]
        y = half_along * _GL_NODES
        values = self.rate_um_s(x[..., None], np.broadcast_to(y, x.shape + y.shape))
        return half_along * values @ _GL_WEIGHTS

    def stripe_integral_numeric(self, offset_m: np.ndarray) -> np.ndarray:
        return DepositionModel.stripe_integral(self, offset_m)

    def stripe_um(self, offset_m: np.ndarray, speed_m_s: float) -> np.ndarray:
        """Thickness (µm) one straight pass at ``speed_m_s`` leaves at lateral ``offset_m``."""
        if speed_m_s <= 0:
            raise ConfigError(f"gun speed must be > 0 m/s, got {speed_m_s}")
        return self.stripe_integral(offset_m) / speed_m_s

    def flow_um_m2_s(self) -> float:
        """Film volume deposited per second, ∫∫ f dA (µm·m²/s), by quadrature of J."""
        b = self.extent_m[0]
        x = b * _GL_NODES
        return float(b * self.stripe_integral(x) @ _GL_WEIGHTS)

    def params(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self)}  # type: ignore[arg-type]

    def with_params(self, **changes: float) -> DepositionModel:
        return replace(self, **changes)  # type: ignore[type-var]


def _check_positive(**values: float) -> None:
    for key, value in values.items():
        if not (np.isfinite(value) and value > 0):
            raise ConfigError(f"{key} must be a positive number, got {value}")


@dataclass(frozen=True)
class ParabolicModel(DepositionModel):
    """The paper's model: f(r) = peak · (1 − r²/R²), r ≤ R (paper: peak = R_mm²/15 µm/s).

    J(x) = peak · 4/3 · (R² − x²)^{3/2} / R².
    """

    radius_m: float = PAPER_RADIUS_M
    peak_rate_um_s: float = paper_peak_rate_um_s(PAPER_RADIUS_M)
    standoff_m: float = PAPER_STANDOFF_M
    name = "parabolic"

    def __post_init__(self) -> None:
        _check_positive(radius_m=self.radius_m, peak_rate_um_s=self.peak_rate_um_s)

    @classmethod
    def paper(cls, radius_m: float = PAPER_RADIUS_M) -> ParabolicModel:
        _check_positive(radius_m=radius_m)
        return cls(radius_m, paper_peak_rate_um_s(radius_m))

    @property
    def extent_m(self) -> tuple[float, float]:
        return (self.radius_m, self.radius_m)

    def rate_um_s(self, across_m, along_m):
        r2 = (np.asarray(across_m) ** 2 + np.asarray(along_m) ** 2) / self.radius_m**2
        return self.peak_rate_um_s * np.clip(1.0 - r2, 0.0, None)

    def stripe_integral(self, offset_m):
        a2 = np.clip(self.radius_m**2 - np.asarray(offset_m, dtype=float) ** 2, 0.0, None)
        return self.peak_rate_um_s * (4.0 / 3.0) * a2**1.5 / self.radius_m**2


@dataclass(frozen=True)
class BetaModel(DepositionModel):
    """Beta distribution f(r) = peak · (1 − r²/R²)^(β−1); β = 2 is the paper's parabola.

    J(x) = peak · B(½, β) · (R² − x²)^{β−½} / R^{2β−2}.
    """

    radius_m: float = PAPER_RADIUS_M
    peak_rate_um_s: float = 240.0
    beta: float = 3.0
    standoff_m: float = PAPER_STANDOFF_M
    name = "beta"

    def __post_init__(self) -> None:
        _check_positive(radius_m=self.radius_m, peak_rate_um_s=self.peak_rate_um_s)
        if not (np.isfinite(self.beta) and self.beta >= 1.0):
            raise ConfigError(f"beta must be >= 1, got {self.beta}")

    @property
    def extent_m(self) -> tuple[float, float]:
        return (self.radius_m, self.radius_m)

    def rate_um_s(self, across_m, along_m):
        r2 = (np.asarray(across_m) ** 2 + np.asarray(along_m) ** 2) / self.radius_m**2
        return self.peak_rate_um_s * np.clip(1.0 - r2, 0.0, None) ** (self.beta - 1.0)

    def stripe_integral(self, offset_m):
        a2 = np.clip(self.radius_m**2 - np.asarray(offset_m, dtype=float) ** 2, 0.0, None)
        scale = self.peak_rate_um_s * beta_fn(0.5, self.beta) / self.radius_m ** (2 * self.beta - 2)
        return scale * a2 ** (self.beta - 0.5)


@dataclass(frozen=True)
class GaussianModel(DepositionModel):
    """Gaussian f(r) = peak · exp(−r²/2σ²), cut off at ``cutoff_sigmas`` · σ.

    J(x) = peak · √(2π) σ · exp(−x²/2σ²) · erf(c_y/√2) with c_y the along-stroke cutoff, so
    the analytic form matches the truncated footprint exactly.
    """

    sigma_m: float = PAPER_RADIUS_M / 2.5
    peak_rate_um_s: float = 240.0
    cutoff_sigmas: float = 2.5
    standoff_m: float = PAPER_STANDOFF_M
    name = "gaussian"

    def __post_init__(self) -> None:
        _check_positive(
            sigma_m=self.sigma_m,
            peak_rate_um_s=self.peak_rate_um_s,
            cutoff_sigmas=self.cutoff_sigmas,
        )

    @property
    def extent_m(self) -> tuple[float, float]:
        r = self.cutoff_sigmas * self.sigma_m
        return (r, r)

    def rate_um_s(self, across_m, along_m):
        r2 = np.asarray(across_m) ** 2 + np.asarray(along_m) ** 2
        inside = r2 <= (self.cutoff_sigmas * self.sigma_m) ** 2
        return np.where(inside, self.peak_rate_um_s * np.exp(-r2 / (2 * self.sigma_m**2)), 0.0)

    def stripe_integral(self, offset_m):
        from scipy.special import erf

        x = np.asarray(offset_m, dtype=float)
        rc = self.cutoff_sigmas * self.sigma_m
        half_chord = np.sqrt(np.clip(rc**2 - x**2, 0.0, None))
        s = self.sigma_m
        return (
            self.peak_rate_um_s
            * math.sqrt(2 * math.pi)
            * s
            * np.exp(-(x**2) / (2 * s**2))
            * erf(half_chord / (math.sqrt(2) * s))
        )


@dataclass(frozen=True)
class EllipticalBetaModel(DepositionModel):
    """Elliptical double-beta footprint, a fan (flat-jet) gun's shape.

    f(x, y) = peak · (1 − x²/b²)^(β_x − 1) · (1 − y²/(a² (1 − x²/b²)))^(β_y − 1)
    on the ellipse x²/b² + y²/a² ≤ 1, with b the radius across the stroke and a along it.
    J(x) = peak · a · B(½, β_y) · (1 − x²/b²)^(β_x − ½).
    """

    across_radius_m: float = 0.090
    along_radius_m: float = 0.040
    peak_rate_um_s: float = 240.0
    beta_across: float = 1.6
    beta_along: float = 2.0
    standoff_m: float = PAPER_STANDOFF_M
    name = "elliptical"

    def __post_init__(self) -> None:
        _check_positive(
            across_radius_m=self.across_radius_m,
            along_radius_m=self.along_radius_m,
            peak_rate_um_s=self.peak_rate_um_s,
        )
        for key in ("beta_across", "beta_along"):
            value = getattr(self, key)
            if not (np.isfinite(value) and value >= 1.0):
                raise ConfigError(f"{key} must be >= 1, got {value}")

    @property
    def extent_m(self) -> tuple[float, float]:
        return (self.across_radius_m, self.along_radius_m)

    def rate_um_s(self, across_m, along_m):
        u = np.clip(1.0 - (np.asarray(across_m) / self.across_radius_m) ** 2, 0.0, None)
        a2 = self.along_radius_m**2 * u
        with np.errstate(divide="ignore", invalid="ignore"):
            w = np.where(a2 > 0, 1.0 - np.asarray(along_m) ** 2 / a2, 0.0)
        w = np.clip(w, 0.0, None)
        return self.peak_rate_um_s * u ** (self.beta_across - 1.0) * w ** (self.beta_along - 1.0)

    def stripe_integral(self, offset_m):
        x = np.asarray(offset_m, dtype=float)
        u = np.clip(1.0 - (x / self.across_radius_m) ** 2, 0.0, None)
        return (
            self.peak_rate_um_s
            * self.along_radius_m
            * beta_fn(0.5, self.beta_along)
            * u ** (self.beta_across - 0.5)
        )


MODEL_NAMES = ("parabolic", "beta", "gaussian", "elliptical")


def model_from_name(name: str, radius_m: float = PAPER_RADIUS_M, **overrides: float):
    """A model of the named family, sized by ``radius_m`` (across-stroke footprint radius).

    Unless overridden, the peak rate is chosen so the model deposits the same film volume
    per second as the paper's parabolic model of that radius: models then differ in shape
    only, and the optimised speeds are comparable.
    """
    _check_positive(radius_m=radius_m)
    if name == "parabolic":
        model: DepositionModel = ParabolicModel.paper(radius_m)
    elif name == "beta":
        model = BetaModel(radius_m=radius_m)
    elif name == "gaussian":
        model = GaussianModel(sigma_m=radius_m / 2.5)
    elif name == "elliptical":
        model = EllipticalBetaModel(across_radius_m=radius_m, along_radius_m=radius_m * 0.5)
    else:
        choices = ", ".join(MODEL_NAMES)
        raise ConfigError(f"unknown deposition model {name!r} (choose from {choices})")
    if overrides:
        model = model.with_params(**overrides)
    if "peak_rate_um_s" not in overrides and name != "parabolic":
        scale = paper_flow_um_m2_s(radius_m) / model.flow_um_m2_s()
        model = model.with_params(peak_rate_um_s=model.peak_rate_um_s * scale)
    return model


@dataclass(frozen=True)
class StandoffScaled(DepositionModel):
    """A model measured at standoff h₀ seen from another standoff h (straight-line cone).

    With k = h₀/h the footprint grows by 1/k and the rate falls by k² (same flow):
    f_h(x, y) = k² f(kx, ky), J_h(x) = k J(kx).
    """

    base: DepositionModel
    standoff_m: float

    def __post_init__(self) -> None:
        _check_positive(standoff_m=self.standoff_m)

    @property
    def name(self) -> str:  # type: ignore[override]
        return self.base.name

    @property
    def _k(self) -> float:
        return self.base.standoff_m / self.standoff_m

    @property
    def extent_m(self) -> tuple[float, float]:
        a, b = self.base.extent_m
        return (a / self._k, b / self._k)

    def rate_um_s(self, across_m, along_m):
        k = self._k
        return k**2 * self.base.rate_um_s(np.asarray(across_m) * k, np.asarray(along_m) * k)

    def stripe_integral(self, offset_m):
        k = self._k
        return k * self.base.stripe_integral(np.asarray(offset_m, dtype=float) * k)

    def params(self) -> dict[str, float]:
        return {**self.base.params(), "standoff_m": self.standoff_m}


def at_standoff(model: DepositionModel, standoff_m: float) -> DepositionModel:
    """``model`` as it sprays from ``standoff_m`` (itself when that is its own standoff)."""
    if abs(standoff_m - model.standoff_m) < 1e-12:
        return model
    if isinstance(model, StandoffScaled):
        model = model.base
    return StandoffScaled(model, standoff_m)
