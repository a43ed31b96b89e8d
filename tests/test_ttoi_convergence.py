"""Convergence plot: atomic write under exactly the given name, format from the suffix."""

from __future__ import annotations

import numpy as np
import pytest

from stack.errors import ConfigError
from stack.ttoi.convergence import plot_convergence

PNG = b"\x89PNG\r\n\x1a\n"


def test_png_written_atomically(tmp_path, monkeypatch):
    import stack.io

    seen = []
    real = stack.io.atomic_path

    def spy(path):
        seen.append(path)
        return real(path)

    monkeypatch.setattr(stack.io, "atomic_path", spy)
    out = plot_convergence(np.array([3.0, 2.0, 2.0, 1.5]), tmp_path / "c.png")
    assert out == tmp_path / "c.png" and out.read_bytes()[:8] == PNG
    assert seen == [tmp_path / "c.png"]  # went through the temp-file + rename helper
    assert [p.name for p in tmp_path.iterdir()] == ["c.png"]  # no temp file left


def test_path_without_suffix_is_kept_as_png(tmp_path):
    out = plot_convergence({"aco": [2.0, 1.0]}, tmp_path / "curve")
    assert out == tmp_path / "curve"
    assert out.read_bytes()[:8] == PNG
    assert [p.name for p in tmp_path.iterdir()] == ["curve"]  # no "curve.png" beside it


def test_suffix_picks_the_format(tmp_path):
    out = plot_convergence({"aco": [2.0, 1.0]}, tmp_path / "curve.SVG")
    assert b"<svg" in out.read_bytes()[:1000]


def test_unsupported_suffix_is_one_line_error(tmp_path):
    with pytest.raises(ConfigError, match=r"cannot write a figure as '\.txt'") as exc:
        plot_convergence({"aco": [2.0, 1.0]}, tmp_path / "curve.txt")
    assert "\n" not in str(exc.value)
    assert list(tmp_path.iterdir()) == []


def test_existing_file_replaced_whole(tmp_path):
    target = tmp_path / "c.png"
    target.write_bytes(b"old")
    plot_convergence([1.0, 0.5], target)
    assert target.read_bytes()[:8] == PNG
