"""A run as a self-contained Meshcat HTML replay, with the film laid on the part."""

from __future__ import annotations

import numpy as np

from stack.errors import ConfigError
from stack.io import write_text_atomic


def save_replay(
    meshcat,
    visualizer,
    workpiece,
    film_points,
    path,
    film_um=None,
    target_um: float | None = None,
    tolerance_um: float | None = None,
):
    """Write the recording as one HTML file (atomically). The part is overlaid with a mesh
    coloured by film thickness at the end: ``film_um`` per workpiece vertex, or per film
    point (mapped to the nearest vertex). Colour scale: target ± 2·tolerance if given,
    else 0 … max."""
    from pathlib import Path

    visualizer.StopRecording()
    visualizer.PublishRecording()
    if workpiece is not None and film_um is not None:
        show_film(
            meshcat, workpiece, film_points, np.asarray(film_um, float), target_um, tolerance_um
        )
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out, meshcat.StaticHtml())
    return out


def show_film(meshcat, workpiece, film_points, film, target_um, tolerance_um) -> None:
    import matplotlib

    mesh = workpiece.mesh
    verts = np.asarray(mesh.vertices)
    if len(film) != len(verts):
        if film_points is None or len(film) != len(film_points):
            raise ConfigError(
                f"film_um has {len(film)} values: need one per workpiece vertex "
                f"({len(verts)}) or per film point"
            )
        from scipy.spatial import cKDTree

        _, nearest = cKDTree(film_points).query(verts)
        film = film[nearest]
    if target_um is not None and tolerance_um:
        lo, hi = target_um - 2 * tolerance_um, target_um + 2 * tolerance_um
    else:
        lo, hi = 0.0, max(float(film.max()), 1e-9)
    colors = matplotlib.colormaps["RdYlBu_r"](np.clip((film - lo) / (hi - lo), 0, 1))[:, :3]
    lifted = verts + 1e-3 * np.asarray(workpiece.vertex_normals)  # above the grey part
    meshcat.SetTriangleColorMesh(
        "/film_thickness",
        np.asfortranarray(lifted.T),
        np.asfortranarray(np.asarray(mesh.faces, np.int32).T),
        np.asfortranarray(colors.T),
    )
