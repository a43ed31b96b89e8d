"""An independent film reference for the coating tests and benchmarks (not part of the library).

Brute force: every gun sample against every surface point, no neighbour search and no reach
radius, written from the formula in docs/paths.md rather than from stack.surface.coating:

    f_s(p) = f_p(ρ₀) · (h₀/h)² · cos β / cos α,   film = Σ_j f_s(p; g_j) Δt_j

with w = p − g, h = w·a, the off-axis offset resolved in the footprint frame (across, along),
ρ₀ = offset · h₀/h, cos α = h/|w|, cos β = n·(g − p)/|g − p|. Only the gun program's
densified samples (``SprayProgram.sub_samples``) are shared with the production code.
No occlusion: the comparison is about which (point, sample) pairs are summed.
"""

from __future__ import annotations

import numpy as np


def reference_film_um(model, program, points, normals, block: int = 4_000_000) -> np.ndarray:
    """Film (µm) at ``points`` (unit ``normals``) from every open-valve gun sample."""
    points = np.asarray(points, float)
    normals = np.asarray(normals, float)
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    guns, axes, along, dwell = program.sub_samples()
    h0 = model.standoff_m
    # footprint frame per sample: 'along' made normal to the axis, 'across' = axis x along
    along = along - np.sum(along * axes, axis=1, keepdims=True) * axes
    norm = np.linalg.norm(along, axis=1, keepdims=True)
    spare = np.cross(axes, np.where(np.abs(axes[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    along = np.where(norm > 1e-9, along / np.maximum(norm, 1e-12), spare)
    along /= np.linalg.norm(along, axis=1, keepdims=True)
    across = np.cross(axes, along)
    film = np.zeros(len(points))
    step = max(1, block // max(len(points), 1))
    for s in range(0, len(guns), step):
        g, a = guns[s : s + step], axes[s : s + step]
        w = points[None, :, :] - g[:, None, :]  # (G, P, 3)
        h = np.einsum("gpk,gk->gp", w, a)
        dist = np.linalg.norm(w, axis=2)
        with np.errstate(divide="ignore", invalid="ignore"):
            k = h0 / h
            x0 = np.einsum("gpk,gk->gp", w, across[s : s + step]) * k
            y0 = np.einsum("gpk,gk->gp", w, along[s : s + step]) * k
            cos_a = h / dist
            cos_b = -np.einsum("gpk,pk->gp", w, normals) / dist
            rate = model.rate_um_s(x0, y0) * k**2 * cos_b / cos_a
        rate = np.where((h > 1e-6) & (cos_b > 0), rate, 0.0)
        film += dwell[s : s + step] @ rate
    return film
