"""Built-in demo workpieces, made in code (metres, painted side facing +z).

``demo:plate``    flat 1.0 m x 0.6 m sheet: the paper's flat-plate calibration test.
``demo:hood``     car-hood-like crowned, doubly-curved open sheet, ~1.4 m wide x 1.1 m deep.
``demo:compound`` closed solid ~1.0 m x 0.6 m x 0.19 m whose top has five distinct surfaces
                  (like the paper's workpiece): a 45 deg chamfer flank, a concave cylindrical
                  trough, a flat plateau, a convex cylindrical hump and a flat ledge, meeting
                  at creases of 40 deg or more.

Curved parts are triangulated far finer than the paper's 2 mm chordal tolerance needs
(the tightest bend here, the 0.17 m trough, allows ~50 mm chords): the grid step (~10-12 mm)
is set by the 60 mm spray radius instead, so coating samples and normals resolve the spray
spot. Creases lie on grid lines so segmentation sees them as sharp edges.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh


def grid_faces(nu: int, nv: int) -> np.ndarray:
    """Triangles of an (nu, nv) vertex grid (index i*nv + j), CCW seen from +z if u=x, v=y."""
    i, j = np.meshgrid(np.arange(nu - 1), np.arange(nv - 1), indexing="ij")
    p00 = (i * nv + j).ravel()
    p10 = p00 + nv
    p01 = p00 + 1
    p11 = p10 + 1
    return np.concatenate(
        [np.column_stack([p00, p10, p11]), np.column_stack([p00, p11, p01])]
    ).astype(np.int64)


def sheet(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> trimesh.Trimesh:
    """Open sheet from (nu, nv) coordinate grids, normals towards +z for a u->x, v->y map."""
    nu, nv = x.shape
    vertices = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    return trimesh.Trimesh(vertices, grid_faces(nu, nv), process=False)


def extrude_profile(x: np.ndarray, z: np.ndarray, length_y: float, step_y: float):
    """Closed solid: the region 0 <= z' <= z(x) under a top profile, extruded along y.

    ``x`` ascending, ``z > 0``. The loop is top (x ascending) then bottom (x descending),
    with vertical walls at both x ends; end caps are strips between profile columns, so the
    solid is watertight and outward-wound by construction.
    """
    x = np.asarray(x, float)
    z = np.asarray(z, float)
    n = len(x)
    loop = np.vstack([np.column_stack([x, z]), np.column_stack([x[::-1], np.zeros(n)])])
    k = len(loop)
    ys = np.linspace(0.0, length_y, max(2, int(np.ceil(length_y / step_y)) + 1))
    ny = len(ys)
    vertices = np.column_stack([np.tile(loop[:, 0], ny), np.repeat(ys, k), np.tile(loop[:, 1], ny)])
    a = np.arange(k)
    b = (a + 1) % k
    ring = np.arange(ny - 1)[:, None] * k
    a0, b0 = (a + ring).ravel(), (b + ring).ravel()
    a1, b1 = a0 + k, b0 + k
    sides = np.concatenate([np.column_stack([a0, b0, b1]), np.column_stack([a0, b1, a1])])
    # caps: column i of the top is loop index i, of the bottom is loop index 2n-1-i
    t0 = np.arange(n - 1)
    t1 = t0 + 1
    q0 = 2 * n - 1 - t0
    q1 = 2 * n - 1 - t1
    cap = np.concatenate([np.column_stack([t0, q1, t1]), np.column_stack([t0, q0, q1])])
    far = cap[:, ::-1] + (ny - 1) * k
    faces = np.concatenate([sides, cap, far]).astype(np.int64)
    return trimesh.Trimesh(vertices, faces, process=False)


def _samples(a: float, b: float, step: float) -> np.ndarray:
    return np.linspace(a, b, max(2, int(np.ceil((b - a) / step)) + 1))


def plate(length_m: float = 1.0, width_m: float = 0.6, step_m: float = 0.01) -> trimesh.Trimesh:
    """Flat sheet centred on the origin in z = 0, normal +z."""
    u = _samples(-length_m / 2, length_m / 2, step_m)
    v = _samples(-width_m / 2, width_m / 2, step_m)
    x, y = np.meshgrid(u, v, indexing="ij")
    return sheet(x, y, np.zeros_like(x))


def hood(step_m: float = 0.012) -> trimesh.Trimesh:
    """Crowned car-hood-like sheet: x front (-) to windshield (+) 1.1 m, y across 1.4 m.

    Plan: width tapers 1.40 m (rear) -> 1.24 m (front), the front edge is bowed forward.
    Height: 60 mm crown across, 30 mm crown fore-aft, ~7 deg rise towards the windshield
    and a roll-off at the nose. Normals stay within ~35 deg of their mean: one patch.
    """
    depth, w_rear, w_front = 1.1, 1.40, 1.24
    nu = int(np.ceil(depth / step_m)) + 1
    nv = int(np.ceil(w_rear / step_m)) + 1
    u, v = np.meshgrid(np.linspace(0, 1, nu), np.linspace(-0.5, 0.5, nv), indexing="ij")
    width = w_front + (w_rear - w_front) * u
    y = v * width
    x_front = -depth / 2 - 0.06 * (1 - (2 * v) ** 2)
    x = x_front + u * (depth / 2 - x_front)
    s = 2 * y / w_rear
    t = x / (depth / 2)
    nose = np.clip((-x - 0.35) / 0.25, 0, None)
    z = 0.06 * (1 - s**2) + 0.03 * (1 - t**2) + 0.12 * (x + depth / 2) - 0.06 * nose**2
    return sheet(x, y, z - z.min())


def compound(step_m: float = 0.01) -> trimesh.Trimesh:
    """Closed solid with five top surfaces along x, extruded 0.6 m along y (base z = 0).

    x [0, 0.12]: 45 deg chamfer flank rising from z = 0.03 to 0.15;
    x [0.12, 0.34]: concave cylindrical trough, chord 0.22 m, walls at +-40 deg, 40 mm deep;
    x [0.34, 0.60]: flat plateau at z = 0.15;
    x [0.60, 0.82]: convex cylindrical hump, chord 0.22 m, +-40 deg, 40 mm high;
    x [0.82, 1.00]: flat ledge at z = 0.15, then a vertical end wall.
    Creases (deg): flank|trough 85, trough|plateau 40, plateau|hump 40, hump|ledge 40.
    The part is centred on x and y.
    """
    half = np.radians(40.0)
    chord = 0.22
    r = chord / 2 / np.sin(half)
    sag = r * (1 - np.cos(half))
    top = 0.15

    def arc(x0: float, sign: float):
        xs = _samples(x0, x0 + chord, step_m)
        xc = x0 + chord / 2
        zc = top + sign * r * np.cos(half)  # trough: centre above (sign=+1), hump: below
        return xs, zc - sign * np.sqrt(r**2 - (xs - xc) ** 2)

    pieces = [
        (_samples(0.0, 0.12, step_m), None),
        arc(0.12, +1.0),
        (_samples(0.34, 0.60, step_m), None),
        arc(0.60, -1.0),
        (_samples(0.82, 1.0, step_m), None),
    ]
    xs, zs = [], []
    for k, (px, pz) in enumerate(pieces):
        if pz is None:
            pz = np.full_like(px, top) if k else 0.03 + px  # flank: 45 deg
        start = 0 if k == 0 else 1  # drop the shared breakpoint
        xs.append(px[start:])
        zs.append(pz[start:])
    x = np.concatenate(xs)
    z = np.concatenate(zs)
    assert abs(sag - 0.04) < 1e-3
    mesh = extrude_profile(x, z, 0.6, step_m)
    mesh.apply_translation([-0.5, -0.3, 0.0])
    return mesh


#: name -> builder; ``load_workpiece("demo:NAME")`` looks parts up here.
DEMO_PARTS: dict[str, Callable[[], trimesh.Trimesh]] = {
    "plate": plate,
    "hood": hood,
    "compound": compound,
}
