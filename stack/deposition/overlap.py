"""Optimal overlap d and gun speed v between neighbouring strokes (reference §1).

Strokes are spaced s = 2R − d. Over one period x ∈ [0, s] the film is
q(x) = Σ_k J(x − k s) / v, summed over every stroke whose footprint reaches the period
(so wide elliptical footprints overlapping three or more strokes are handled).

The paper's objective, with u = 1/v and ⟨·⟩ the mean over the period:

    E(d, v) = ⟨(q_d − u J)²⟩ + (u J_max − q_d)² + (q_d − u J_min)²

∂E/∂u = 0 (equivalently ∂E/∂v = 0, since du/dv = −1/v² ≠ 0) is linear in u:

    u (⟨J²⟩ + J_max² + J_min²) = q_d (⟨J⟩ + J_max + J_min)
    ⇒ v(d) = (⟨J²⟩ + J_max² + J_min²) / (q_d (⟨J⟩ + J_max + J_min))

The printed formula in the paper has minus signs in the numerator, which would give a
negative speed for every d (⟨J²⟩ < J_max² + J_min² always). E(d, v(d)) is then minimised
over d ∈ [0, R] by golden-section search, R being the across-stroke footprint radius.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from stack.deposition.models import DepositionModel
from stack.errors import ConfigError

PERIOD_SAMPLES = 2049
BRACKET_SAMPLES = 13
GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


@dataclass(frozen=True)
class PeriodProfile:
    """Stripe integral of all strokes over one period [0, s] of a raster with spacing s."""

    spacing_m: float
    offsets_m: np.ndarray  # (n,)
    integral: np.ndarray  # (n,) Σ_k J(x − k s), µm·m/s
    mean: float  # ⟨J⟩
    mean_square: float  # ⟨J²⟩
    maximum: float
    minimum: float


def period_profile(
    model: DepositionModel, spacing_m: float, samples: int = PERIOD_SAMPLES
) -> PeriodProfile:
    """Sum the stripe integrals of every stroke reaching [0, spacing_m] (vectorised)."""
    if not spacing_m > 0:
        raise ConfigError(f"stroke spacing must be > 0, got {spacing_m}")
    x = np.linspace(0.0, spacing_m, samples)
    reach = model.across_extent_m
    k = np.arange(-math.ceil(reach / spacing_m), math.ceil(reach / spacing_m) + 2)
    total = model.stripe_integral(x[:, None] - k[None, :] * spacing_m).sum(axis=1)
    mean = float(np.trapezoid(total, x) / spacing_m)
    mean_square = float(np.trapezoid(total**2, x) / spacing_m)
    return PeriodProfile(
        spacing_m, x, total, mean, mean_square, float(total.max()), float(total.min())
    )


def speed_for_overlap(model: DepositionModel, overlap_m: float, target_um: float) -> float:
    """Closed-form optimal gun speed v(d) (m/s) from ∂E/∂v = 0."""
    p = period_profile(model, 2 * model.across_extent_m - overlap_m)
    return (p.mean_square + p.maximum**2 + p.minimum**2) / (
        target_um * (p.mean + p.maximum + p.minimum)
    )


def objective(
    model: DepositionModel, overlap_m: float, speed_m_s: float, target_um: float
) -> float:
    """The paper's E(d, v) in µm² (eq. 4)."""
    p = period_profile(model, 2 * model.across_extent_m - overlap_m)
    q = p.integral / speed_m_s
    e1 = float(np.trapezoid((target_um - q) ** 2, p.offsets_m) / p.spacing_m)
    return e1 + (p.maximum / speed_m_s - target_um) ** 2 + (target_um - p.minimum / speed_m_s) ** 2


def objective_at_best_speed(model: DepositionModel, overlap_m: float, target_um: float) -> float:
    return objective(model, overlap_m, speed_for_overlap(model, overlap_m, target_um), target_um)


def golden_section(func, lo: float, hi: float, tol: float) -> tuple[float, int]:
    """Minimise a unimodal ``func`` on [lo, hi] to ``tol``; returns (best point, evaluations).

    Returns the best point evaluated rather than the bracket midpoint: E(d) has a kink at
    its optimum (where the thickest spot jumps from stroke centre to overlap), so the
    midpoint can be measurably worse than a probe next to it.
    """
    a, b = lo, hi
    c, d = b - GOLDEN * (b - a), a + GOLDEN * (b - a)
    fc, fd = func(c), func(d)
    best = min((fc, c), (fd, d))
    evaluations = 2
    while b - a > tol:
        if fc <= fd:
            b, d, fd = d, c, fc
            c = b - GOLDEN * (b - a)
            fc = func(c)
            best = min(best, (fc, c))
        else:
            a, c, fc = c, d, fd
            d = a + GOLDEN * (b - a)
            fd = func(d)
            best = min(best, (fd, d))
        evaluations += 1
    return best[1], evaluations


@dataclass(frozen=True)
class OverlapResult:
    """Optimal raster for one deposition model and film target."""

    model: DepositionModel
    target_um: float
    tolerance_um: float
    overlap_m: float
    spacing_m: float
    speed_m_s: float
    objective_um2: float
    thickness_min_um: float
    thickness_max_um: float
    thickness_mean_um: float
    thickness_std_um: float
    within_tolerance_fraction: float
    evaluations: int
    overlap_at_search_bound: bool = False

    def to_json(self) -> dict:
        """Flat summary in the CLI's units (mm, mm/s, µm)."""
        return {
            "model": self.model.name,
            "model_params": {k: float(v) for k, v in self.model.params().items()},
            "target_um": self.target_um,
            "tolerance_um": self.tolerance_um,
            "overlap_mm": self.overlap_m * 1e3,
            "spacing_mm": self.spacing_m * 1e3,
            "speed_mm_s": self.speed_m_s * 1e3,
            "thickness_min_um": self.thickness_min_um,
            "thickness_max_um": self.thickness_max_um,
            "thickness_mean_um": self.thickness_mean_um,
            "thickness_std_um": self.thickness_std_um,
            "within_tolerance_fraction": self.within_tolerance_fraction,
            "objective": self.objective_um2,
            "evaluations": self.evaluations,
            "overlap_at_search_bound": self.overlap_at_search_bound,
        }


def evaluate_raster(
    model: DepositionModel,
    overlap_m: float,
    speed_m_s: float,
    target_um: float,
    tolerance_um: float,
    evaluations: int = 0,
) -> OverlapResult:
    """Film statistics over one period of a raster with the given overlap and speed."""
    p = period_profile(model, 2 * model.across_extent_m - overlap_m)
    q = p.integral / speed_m_s
    x = p.offsets_m
    mean = float(np.trapezoid(q, x) / p.spacing_m)
    std = math.sqrt(max(float(np.trapezoid((q - mean) ** 2, x) / p.spacing_m), 0.0))
    inside = (np.abs(q - target_um) <= tolerance_um).astype(float)
    return OverlapResult(
        model=model,
        target_um=target_um,
        tolerance_um=tolerance_um,
        overlap_m=overlap_m,
        spacing_m=p.spacing_m,
        speed_m_s=speed_m_s,
        objective_um2=objective(model, overlap_m, speed_m_s, target_um),
        thickness_min_um=float(q.min()),
        thickness_max_um=float(q.max()),
        thickness_mean_um=mean,
        thickness_std_um=std,
        within_tolerance_fraction=float(np.trapezoid(inside, x) / p.spacing_m),
        evaluations=evaluations,
    )


def optimise_overlap(
    model: DepositionModel,
    target_um: float = 50.0,
    tolerance_um: float = 10.0,
    overlap_tol_m: float = 1e-6,
) -> OverlapResult:
    """Golden-section search for d ∈ [0, R] with v = v(d) in closed form (the paper's method).

    E has no term for spray time, so past d = R it keeps falling as strokes crowd together
    (E → 0 as the spacing → 0): the bound R is what makes it a trade-off. Peaked footprints
    (Gaussian, β > 2) end on that bound, and the result says so.
    """
    if not (np.isfinite(target_um) and target_um > 0):
        raise ConfigError(f"target thickness must be > 0 µm, got {target_um}")
    if not (np.isfinite(tolerance_um) and tolerance_um > 0):
        raise ConfigError(f"thickness tolerance must be > 0 µm, got {tolerance_um}")
    radius = model.across_extent_m
    upper = radius

    def cost(d: float) -> float:
        return objective_at_best_speed(model, d, target_um)

    # E(d) is unimodal on [0, R] for the paper's parabola but not in general (several strokes
    # overlapping make ripples): a coarse scan picks the bracket, golden section refines it.
    coarse = np.linspace(0.0, upper, BRACKET_SAMPLES)
    values = [cost(d) for d in coarse]
    best = int(np.argmin(values))
    lo, hi = coarse[max(best - 1, 0)], coarse[min(best + 1, BRACKET_SAMPLES - 1)]
    overlap, evaluations = golden_section(cost, lo, hi, overlap_tol_m)
    # On a monotone stretch the minimum is the bracket end itself, not tol/2 inside it.
    overlap = min((overlap, lo, hi), key=cost)
    evaluations += BRACKET_SAMPLES + 3
    speed = speed_for_overlap(model, overlap, target_um)
    result = evaluate_raster(model, overlap, speed, target_um, tolerance_um, evaluations)
    at_bound = upper - overlap < 10 * overlap_tol_m
    return replace(result, overlap_at_search_bound=bool(at_bound))
