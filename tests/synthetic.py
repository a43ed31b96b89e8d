"""Synthetic test cases (not part of the library): a raster over a crowned panel and the
panel's mesh, for the IK / timing / simulator tests and their benchmarks."""

from __future__ import annotations

import math

import numpy as np

from stack.surface.raster import GunPath


def synthetic_raster_path(
    center=(0.95, 0.0, 0.6),
    size=(1.1, 1.4),
    crown_radius_m: float = 3.0,
    standoff_m: float = 0.10,
    spacing_m: float = 0.07,
    step_m: float = 0.01,
    lead_m: float = 0.06,
    speed_m_s: float = 0.2563,
    air_poses: int = 5,
    air_lift_m: float = 0.03,
) -> GunPath:
    """A raster over a crowned (spherical cap) panel, normal +z, for tests and benchmarks.

    Strokes run along y (``size[1]``) and step in x (``size[0]``), alternating direction;
    each stroke has ``lead_m`` valve-off lead-in/lead-out past the panel edge, neighbouring
    strokes are joined by ``air_poses`` air-move poses lifted by ``air_lift_m``.
    """
    from stack.surface.raster import Stroke

    c = np.asarray(center, float)
    R = crown_radius_m

    def surf(x, y):
        dx, dy = x - c[0], y - c[1]
        z = c[2] + np.sqrt(R * R - dx * dx - dy * dy) - R
        n = np.stack([dx, dy, z - c[2] + R], axis=-1) / R
        return np.stack([x, y, z], axis=-1), n

    xs = c[0] + np.arange(-size[0] / 2 + spacing_m / 2, size[0] / 2, spacing_m)
    half = size[1] / 2
    ys = np.arange(-half - lead_m, half + lead_m + 1e-9, step_m)
    strokes = []
    for i, x in enumerate(xs):
        y = ys if i % 2 == 0 else ys[::-1]
        sp, n = surf(np.full_like(y, x), y + c[1])
        on = np.abs(y) <= half + 1e-9
        strokes.append(
            Stroke(
                patch=0,
                index=i,
                points=sp + standoff_m * n,
                axes=-n,
                surface_points=sp,
                valve_on=on,
                speed_m_s=np.full(len(y), speed_m_s),
            )
        )
    P, A, S, V, SP = [], [], [], [], []
    for i, st in enumerate(strokes):
        if i > 0:
            p0, p1 = strokes[i - 1].points[-1], st.points[0]
            a0, a1 = strokes[i - 1].axes[-1], st.axes[0]
            for t in np.linspace(0, 1, air_poses + 2)[1:-1]:
                a = (1 - t) * a0 + t * a1
                a /= np.linalg.norm(a)
                P.append((1 - t) * p0 + t * p1 - a * air_lift_m * math.sin(math.pi * t))
                A.append(a)
                S.append(-1)
                V.append(False)
                SP.append(math.nan)
        P.extend(st.points)
        A.extend(st.axes)
        S.extend([i] * len(st.points))
        V.extend(st.valve_on)
        SP.extend(st.speed_m_s)
    return GunPath(
        points=np.array(P),
        axes=np.array(A),
        stroke_id=np.array(S, dtype=int),
        valve_on=np.array(V, dtype=bool),
        speed_m_s=np.array(SP),
        strokes=strokes,
    )


def synthetic_panel_mesh(
    center=(0.95, 0.0, 0.6), size=(1.1, 1.4), crown_radius_m=3.0, cell_m: float = 0.05
):
    """Triangle mesh (trimesh, metres, normals +z-ish) of the panel of
    :func:`synthetic_raster_path`, for collision tests."""
    import trimesh

    c = np.asarray(center, float)
    nx = max(2, int(round(size[0] / cell_m)) + 1)
    ny = max(2, int(round(size[1] / cell_m)) + 1)
    x, y = np.meshgrid(
        np.linspace(-size[0] / 2, size[0] / 2, nx),
        np.linspace(-size[1] / 2, size[1] / 2, ny),
        indexing="ij",
    )
    z = np.sqrt(crown_radius_m**2 - x**2 - y**2) - crown_radius_m
    verts = np.column_stack([x.ravel() + c[0], y.ravel() + c[1], z.ravel() + c[2]])
    faces = []
    for i in range(nx - 1):
        for j in range(ny - 1):
            a, b, d, e = i * ny + j, (i + 1) * ny + j, i * ny + j + 1, (i + 1) * ny + j + 1
            faces += [[a, b, e], [a, e, d]]
    return trimesh.Trimesh(verts, np.array(faces), process=False)
