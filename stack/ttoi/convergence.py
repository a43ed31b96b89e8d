"""Convergence curve (the paper's Fig. 3): best tour length per iteration, as a PNG."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from stack.errors import ConfigError


def figure_format(path: str | Path) -> str:
    """The format a figure at ``path`` is written in: its suffix, or ``png`` without one.

    An unsupported suffix is a one-line :class:`~stack.errors.ConfigError` (callers check
    it before the long work that produces the figure).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    path = Path(path)
    fmt = path.suffix.lstrip(".").lower() or "png"
    supported = FigureCanvasAgg.get_supported_filetypes()
    if fmt not in supported:
        raise ConfigError(
            f"{path}: cannot write a figure as '.{fmt}'; use one of "
            + ", ".join(f".{k}" for k in sorted(supported))
            + " (no suffix: PNG)"
        )
    return fmt


def plot_convergence(
    histories: Mapping[str, np.ndarray] | np.ndarray,
    path: str | Path,
    *,
    unit: str = "m",
    title: str = "TTOI convergence",
) -> Path:
    """Draw best-so-far tour length vs iteration for one or several methods; returns path.

    The file is written atomically (temp file + rename, :func:`stack.io.save_figure_atomic`)
    under exactly ``path``: its suffix picks the format (``.png``, ``.svg``, ``.pdf``, ...);
    a path without a suffix is kept as given and written as PNG (nothing is appended).  An
    unsupported suffix is a one-line ConfigError before anything is written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from stack.io import save_figure_atomic

    path = Path(path)
    fmt = figure_format(path)
    if not isinstance(histories, Mapping):
        histories = {"best tour length": histories}
    fig, ax = plt.subplots(figsize=(6.0, 3.6), dpi=120)
    try:
        for name, h in histories.items():
            h = np.asarray(h, float)
            ax.plot(np.arange(len(h)), h, label=name, lw=1.6)
        ax.set_xlabel("iteration")
        ax.set_ylabel(f"tour length / {unit}")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        save_figure_atomic(path, lambda tmp, _fmt: fig.savefig(tmp, format=fmt))
    finally:
        plt.close(fig)
    return path
