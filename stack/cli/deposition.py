"""`spraystack deposition`: optimal stroke overlap and gun speed for a deposition model."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from stack.deposition.fit import fit_stripe, read_stripe_csv
from stack.deposition.models import MODEL_NAMES, model_from_name
from stack.deposition.overlap import optimise_overlap
from stack.errors import ConfigError

MM = 1e-3


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", default="parabolic", help=f"one of {', '.join(MODEL_NAMES)}")
    p.add_argument("--radius-mm", type=float, default=60.0, help="spray radius R across the stroke")
    p.add_argument("--target-um", type=float, default=50.0, help="target film thickness q_d")
    p.add_argument("--tolerance-um", type=float, default=10.0, help="allowed deviation from q_d")
    p.add_argument("--stripe", type=Path, metavar="FILE.csv", help="fit the model to a stripe test")
    p.add_argument("--stripe-speed-mm-s", type=float, metavar="V", help="stripe's gun speed")
    p.add_argument("--stripe-standoff-mm", type=float, default=100.0, help="stripe's standoff (mm)")
    p.add_argument("--plot", type=Path, metavar="FILE.png", help="draw the film across strokes")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    if args.model not in MODEL_NAMES:
        choices = ", ".join(MODEL_NAMES)
        raise ConfigError(f"--model: unknown model {args.model!r} (choose {choices})")
    for flag, value in (
        ("--radius-mm", args.radius_mm),
        ("--target-um", args.target_um),
        ("--tolerance-um", args.tolerance_um),
    ):
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f"{flag} must be a positive number, got {value:g}")
    fit = None
    if args.stripe is not None:
        if args.stripe_speed_mm_s is None:
            raise ConfigError("--stripe needs --stripe-speed-mm-s (the stripe's gun speed)")
        measurement = read_stripe_csv(
            args.stripe, args.stripe_speed_mm_s * MM, args.stripe_standoff_mm * MM
        )
        fit = fit_stripe(measurement, args.model)
        model = fit.model
    else:
        if args.stripe_speed_mm_s is not None:
            raise ConfigError("--stripe-speed-mm-s given without --stripe")
        model = model_from_name(args.model, args.radius_mm * MM)
    result = optimise_overlap(model, args.target_um, args.tolerance_um)
    if args.plot is not None:
        from stack.deposition.plot import plot_overlap

        plot_overlap(result, args.plot)
    summary = result.to_json()
    if fit is not None:
        summary["stripe_fit"] = fit.to_json()
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"model            {model.name}  {summary['model_params']}")
        if fit is not None:
            print(
                f"stripe fit       rms residual {fit.rms_residual_um:.2f} µm, "
                f"max {fit.max_abs_residual_um:.2f} µm over {fit.residuals_um.size} points"
            )
        print(f"overlap d        {summary['overlap_mm']:.2f} mm")
        if result.overlap_at_search_bound:
            print("                 (at the search bound d = R: the footprint wants more overlap)")
        print(f"stroke spacing   {summary['spacing_mm']:.2f} mm")
        print(f"gun speed v      {summary['speed_mm_s']:.1f} mm/s")
        print(
            f"film             mean {result.thickness_mean_um:.2f}"
            f"  min {result.thickness_min_um:.2f}  max {result.thickness_max_um:.2f}"
            f"  std {result.thickness_std_um:.2f} µm"
        )
        print(
            f"within {args.target_um:g} ± {args.tolerance_um:g} µm: "
            f"{100 * result.within_tolerance_fraction:.1f} % of the period"
        )
        print(f"objective E      {result.objective_um2:.3f} µm²")
    return 0
