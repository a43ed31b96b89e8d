"""Regenerate examples/stripe_synthetic.csv: a SYNTHETIC flat-plate stripe test.

Beta footprint, R = 65 mm, β = 2.6, peak 300 µm/s, sprayed at 300 mm/s from 100 mm, stripe
centred 1.5 mm off the nominal line, measured every 4 mm with Gaussian gauge noise of
0.5 µm (seed 7). Not measured data: it exists so the fitting path can be run and tested.
"""

from pathlib import Path

import numpy as np

from stack.deposition import BetaModel

TRUE_MODEL = BetaModel(radius_m=0.065, peak_rate_um_s=300.0, beta=2.6)
SPEED_M_S = 0.300
CENTRE_M = 0.0015
NOISE_UM = 0.5
SEED = 7


def synthetic_stripe() -> tuple[np.ndarray, np.ndarray]:
    offsets_mm = np.arange(-80.0, 80.0 + 1e-9, 4.0)
    clean = TRUE_MODEL.stripe_um(offsets_mm * 1e-3 - CENTRE_M, SPEED_M_S)
    noisy = clean + np.random.default_rng(SEED).normal(0.0, NOISE_UM, clean.shape)
    return offsets_mm, np.clip(noisy, 0.0, None)


def main() -> None:
    offsets_mm, thickness_um = synthetic_stripe()
    lines = [
        "# SYNTHETIC stripe test (not measured): see examples/make_stripe_example.py",
        "# beta model R=65 mm beta=2.6 peak=300 um/s, speed 300 mm/s, standoff 100 mm,",
        "# centre +1.5 mm, gauge noise 0.5 um (seed 7)",
        "offset_mm,thickness_um",
    ]
    lines += [f"{x:.1f},{q:.2f}" for x, q in zip(offsets_mm, thickness_um, strict=True)]
    Path(__file__).with_name("stripe_synthetic.csv").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
