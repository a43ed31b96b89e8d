"""Convergence curve (the paper's Fig. 3): best tour length per iteration, as a PNG."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np


def plot_convergence(
    histories: Mapping[str, np.ndarray] | np.ndarray,
    path: str | Path,
    *,
    unit: str = "m",
    title: str = "TTOI convergence",
) -> Path:
    """Draw best-so-far tour length vs iteration for one or several methods; returns path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not isinstance(histories, Mapping):
        histories = {"best tour length": histories}
    fig, ax = plt.subplots(figsize=(6.0, 3.6), dpi=120)
    for name, h in histories.items():
        h = np.asarray(h, float)
        ax.plot(np.arange(len(h)), h, label=name, lw=1.6)
    ax.set_xlabel("iteration")
    ax.set_ylabel(f"tour length / {unit}")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path
