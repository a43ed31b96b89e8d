"""Regenerate the small CAD-like test meshes in this folder (run from the repo root).

    .venv/bin/python tests/data/make_test_meshes.py

block_pocket_mm.stl   machined block 200 x 120 x 40 mm, 6 mm fillets on the top edges, a
                      80 x 60 x 15 mm pocket (2 deg draft, 4 mm floor fillets); CAD-style
                      coarse binary STL (triangle soup, long edges on the flats), in mm.
panel_bent_m.ply      sheet-metal panel in metres: 0.40 m flat, 30 mm bend radius up 75 deg,
                      0.15 m flange; 0.30 m wide; open sheet, normals +z side.
panel_messy_m.obj     the same panel with every 7th face reversed, 5 duplicated faces and
                      3 degenerate faces (for repair counts).
corrupt.stl           binary STL whose header promises 1000 triangles but holds 2.
nan_vertices.obj      4 triangles, 2 vertices with NaN/inf coordinates.
"""

from __future__ import annotations

import os
import struct

import numpy as np
import trimesh

HERE = os.path.dirname(os.path.abspath(__file__))


def heightfield_solid(xs, ys, z):
    """Watertight solid between z = 0 and the height field z[i, j] over grid xs x ys."""
    nx, ny = len(xs), len(ys)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    top = np.column_stack([gx.ravel(), gy.ravel(), z.ravel()])
    bottom = top * [1, 1, 0]
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
    p = (i * ny + j).ravel()
    quads = np.column_stack([p, p + ny, p + ny + 1, p + 1])
    tri_top = np.vstack([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    n = nx * ny
    tri_bottom = tri_top[:, ::-1] + n
    ring = np.concatenate(
        [
            np.arange(nx) * ny,  # j = 0
            (nx - 1) * ny + np.arange(1, ny),  # i = nx-1
            (nx - 1) * ny + ny - 1 - ny * np.arange(1, nx),  # j = ny-1, backwards
            np.arange(ny - 2, 0, -1),  # i = 0, backwards
        ]
    )
    a, b = ring, np.roll(ring, -1)
    walls = np.vstack([np.column_stack([a, b + n, b]), np.column_stack([a, a + n, b + n])])
    mesh = trimesh.Trimesh(np.vstack([top, bottom]), np.vstack([tri_top, tri_bottom, walls]))
    trimesh.repair.fix_normals(mesh)
    assert mesh.is_watertight and mesh.volume > 0
    return mesh


def block_pocket_mm() -> trimesh.Trimesh:
    w, length, h = 200.0, 120.0, 40.0
    r, rf, depth, draft = 6.0, 4.0, 15.0, 15.0 * np.tan(np.radians(2.0))
    px, py = (60.0, 140.0), (30.0, 90.0)
    fil = r * (1 - np.cos(np.linspace(0, np.pi / 2, 5)))  # outer fillet samples

    def axis(size, lo, hi):
        pocket = draft + rf * (1 - np.cos(np.linspace(0, np.pi / 2, 4)))
        return np.unique(
            np.concatenate([fil, size - fil, [lo], lo + pocket, [hi], hi - pocket]).round(6)
        )

    xs, ys = axis(w, *px), axis(length, *py)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")

    # edge fillets blended into spherical corners, as a CAD fillet would
    ex = np.clip(r - np.minimum(gx, w - gx), 0, None)
    ey = np.clip(r - np.minimum(gy, length - gy), 0, None)
    top = h - r + np.sqrt(np.clip(r**2 - ex**2 - ey**2, 0, None))
    e = np.minimum(np.minimum(gx - px[0], px[1] - gx), np.minimum(gy - py[0], py[1] - gy))
    floor = h - depth
    wall = h - (depth - rf) * np.clip(e / draft, 0, 1)
    ef = np.clip(e - draft, 0, rf)
    fl = floor + rf - np.sqrt(np.clip(rf**2 - (rf - ef) ** 2, 0, None))
    z = np.where(e <= 0, top, np.where(e <= draft, wall, fl))
    return heightfield_solid(xs, ys, z)


def panel_bent_m() -> trimesh.Trimesh:
    bend_r, bend = 0.03, np.radians(75.0)
    s_flat, s_bend, s_flange, width = 0.40, bend_r * bend, 0.15, 0.30
    s = np.concatenate(
        [
            np.linspace(0, s_flat, 21),
            s_flat + np.linspace(0, s_bend, 5)[1:],
            s_flat + s_bend + np.linspace(0, s_flange, 9)[1:],
        ]
    )
    t = np.clip((s - s_flat) / bend_r, 0, bend)  # bend angle along the profile
    x = np.where(s <= s_flat, s, s_flat + bend_r * np.sin(t))
    z = np.where(s <= s_flat, 0.0, bend_r * (1 - np.cos(t)))
    beyond = s > s_flat + s_bend
    x = np.where(beyond, s_flat + bend_r * np.sin(bend) + (s - s_flat - s_bend) * np.cos(bend), x)
    z = np.where(beyond, bend_r * (1 - np.cos(bend)) + (s - s_flat - s_bend) * np.sin(bend), z)
    ys = np.linspace(0, width, 16)
    nu, nv = len(s), len(ys)
    vertices = np.column_stack([np.repeat(x, nv), np.tile(ys, nu), np.repeat(z, nv)])
    i, j = np.meshgrid(np.arange(nu - 1), np.arange(nv - 1), indexing="ij")
    p = (i * nv + j).ravel()
    faces = np.vstack(
        [np.column_stack([p, p + nv, p + nv + 1]), np.column_stack([p, p + nv + 1, p + 1])]
    )
    return trimesh.Trimesh(vertices, faces, process=False)


def panel_messy_m(panel: trimesh.Trimesh) -> trimesh.Trimesh:
    faces = panel.faces.copy()
    faces[3::7] = faces[3::7, ::-1]
    degenerate = np.array([[0, 0, 1], [2, 3, 3], [5, 5, 5]])
    faces = np.vstack([faces, faces[10:15], degenerate])
    return trimesh.Trimesh(panel.vertices, faces, process=False)


def main():
    block_pocket_mm().export(os.path.join(HERE, "block_pocket_mm.stl"))
    panel = panel_bent_m()
    panel.export(os.path.join(HERE, "panel_bent_m.ply"))
    panel_messy_m(panel).export(os.path.join(HERE, "panel_messy_m.obj"))
    with open(os.path.join(HERE, "corrupt.stl"), "wb") as f:
        f.write(b"binary STL exported by nothing".ljust(80, b"\0"))
        f.write(struct.pack("<I", 1000))
        f.write(b"\x00" * 50 * 2)
    with open(os.path.join(HERE, "nan_vertices.obj"), "w") as f:
        f.write("# two bad vertices\n")
        for v in ["0 0 0", "1 0 0", "1 1 nan", "0 1 0", "0.5 0.5 inf"]:
            f.write(f"v {v}\n")
        for face in ["1 2 3", "1 3 4", "2 5 3", "1 5 2"]:
            f.write(f"f {face}\n")


if __name__ == "__main__":
    main()
