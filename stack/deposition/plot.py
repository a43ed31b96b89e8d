"""Pictures for the deposition stage."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from stack.deposition.fit import StripeFit
from stack.deposition.overlap import OverlapResult
from stack.io import save_figure_atomic


def plot_overlap(result: OverlapResult, path: str | Path, strokes: int = 5) -> None:
    """Thickness across ``strokes`` neighbouring strokes: each stroke's share and their sum."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    model, s, v = result.model, result.spacing_m, result.speed_m_s
    reach = model.across_extent_m
    centres = (np.arange(strokes) - (strokes - 1) / 2) * s
    x = np.linspace(centres[0] - reach, centres[-1] + reach, 1600)
    own = model.stripe_um(x[None, :] - centres[:, None], v)
    total = own.sum(axis=0)
    fig, ax = plt.subplots(figsize=(9, 4.5))
    q_d, tol = result.target_um, result.tolerance_um
    ax.axhspan(q_d - tol, q_d + tol, color="tab:green", alpha=0.12, label=f"{q_d:g} ± {tol:g} µm")
    ax.axhline(q_d, color="tab:green", lw=1)
    for i, row in enumerate(own):
        ax.plot(x * 1e3, row, color="0.55", lw=0.9, ls="--", label="one stroke" if i == 0 else None)
    ax.plot(x * 1e3, total, color="tab:blue", lw=2, label="film")
    for c in centres:
        ax.axvline(c * 1e3, color="0.85", lw=0.6, zorder=0)
    ax.set_xlabel("offset across strokes (mm)")
    ax.set_ylabel("film thickness (µm)")
    ax.set_title(
        f"{model.name}: overlap d = {result.overlap_m * 1e3:.1f} mm, spacing "
        f"{result.spacing_m * 1e3:.1f} mm, v = {v * 1e3:.1f} mm/s"
    )
    ax.legend(loc="upper right", fontsize=8)
    ax.set_ylim(0, max(total.max(), q_d + tol) * 1.15)
    fig.tight_layout()
    save_figure_atomic(path, lambda tmp, fmt: fig.savefig(tmp, format=fmt, dpi=120))
    plt.close(fig)


def plot_stripe_fit(fit: StripeFit, path: str | Path) -> None:
    """Measured stripe, fitted profile and residuals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = fit.measurement
    x = np.linspace(m.offsets_m.min(), m.offsets_m.max(), 800)
    fig, (ax, axr) = plt.subplots(2, 1, figsize=(8, 5), sharex=True, height_ratios=[3, 1])
    ax.plot(m.offsets_m * 1e3, m.thickness_um, "o", ms=3, label="measured")
    ax.plot(x * 1e3, fit.model.stripe_um(x - fit.centre_offset_m, m.speed_m_s), label="fit")
    ax.set_ylabel("thickness (µm)")
    ax.legend()
    ax.set_title(f"stripe fit, {fit.model.name}: rms residual {fit.rms_residual_um:.2f} µm")
    axr.axhline(0, color="0.6", lw=0.8)
    axr.plot(m.offsets_m * 1e3, fit.residuals_um, ".", ms=3)
    axr.set_xlabel("offset (mm)")
    axr.set_ylabel("residual (µm)")
    fig.tight_layout()
    save_figure_atomic(path, lambda tmp, fmt: fig.savefig(tmp, format=fmt, dpi=120))
    plt.close(fig)
