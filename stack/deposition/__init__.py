"""Paint deposition models, stripe fitting and the overlap/speed optimiser (reference §1)."""

from stack.deposition.fit import StripeFit, StripeMeasurement, fit_stripe, read_stripe_csv
from stack.deposition.models import (
    MODEL_NAMES,
    BetaModel,
    DepositionModel,
    EllipticalBetaModel,
    GaussianModel,
    ParabolicModel,
    model_from_name,
)
from stack.deposition.overlap import (
    OverlapResult,
    evaluate_raster,
    objective,
    optimise_overlap,
    period_profile,
    speed_for_overlap,
)

__all__ = [
    "MODEL_NAMES",
    "BetaModel",
    "DepositionModel",
    "EllipticalBetaModel",
    "GaussianModel",
    "OverlapResult",
    "ParabolicModel",
    "StripeFit",
    "StripeMeasurement",
    "evaluate_raster",
    "fit_stripe",
    "model_from_name",
    "objective",
    "optimise_overlap",
    "period_profile",
    "read_stripe_csv",
    "speed_for_overlap",
]
