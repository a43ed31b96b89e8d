"""Transition costs between end vertices (reference §2: D = {d_ij} from Floyd's algorithm).

A transition cost is anything with ``matrix(points, axes) -> (M, M)`` (or a plain callable
with that signature): the cost of the gun going from end vertex i to end vertex j while the
valve is off.  It must be symmetric (the paper's graph is undirected; the local searches
use it), non-negative and finite.  Implementations here:

* :class:`EuclideanCost` - straight-line distance (JSON instances, no normals known);
* :class:`AirMoveCost` - the move the gun really makes: retract along the surface normal
  (i.e. along -axis) by ``retract``, move, approach; with an ``obstacle`` mesh the move
  goes around the part by the shortest path through a visibility graph.

A later stage can plug in joint-space travel time from the robot model by providing its
own ``matrix``; nothing else in TTOI depends on what the cost means.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from scipy.sparse import csgraph
from scipy.spatial.distance import cdist

from stack.errors import ConfigError, PlanningError


@runtime_checkable
class TransitionCost(Protocol):
    """Pluggable transition cost (see module docstring)."""

    def matrix(self, points: np.ndarray, axes: np.ndarray) -> np.ndarray: ...


class EuclideanCost:
    """Straight-line distance between end vertices; the axes are ignored."""

    def matrix(self, points: np.ndarray, axes: np.ndarray | None = None) -> np.ndarray:
        return cdist(points, points)

    def polyline(self, p0, ax0, p1, ax1) -> np.ndarray:
        return np.array([p0, p1], float)


def cost_matrix(cost, points: np.ndarray, axes: np.ndarray | None = None) -> np.ndarray:
    """Evaluate ``cost`` on the vertices and check the result is a usable cost matrix."""
    points = np.asarray(points, float)
    if axes is None:
        axes = np.full_like(points, np.nan)
    fn = cost.matrix if hasattr(cost, "matrix") else cost
    C = np.array(fn(points, axes), dtype=float)
    M = len(points)
    if C.shape != (M, M):
        raise ConfigError(f"transition cost returned shape {C.shape}, expected {(M, M)}")
    if not np.all(np.isfinite(C)) or np.any(C < 0):
        raise ConfigError("transition cost must be finite and non-negative")
    scale = max(float(C.max()), 1e-12)
    if not np.allclose(C, C.T, rtol=1e-9, atol=1e-9 * scale):
        raise ConfigError("transition cost must be symmetric (the TTOI graph is undirected)")
    C = 0.5 * (C + C.T)
    np.fill_diagonal(C, 0.0)
    return C


def segments_blocked(a: np.ndarray, b: np.ndarray, vertices, faces, eps=1e-9) -> np.ndarray:
    """For S segments a[s]->b[s], True where the open segment crosses a mesh triangle.

    Vectorised Möller-Trumbore over (segments x triangles), chunked to bound memory.
    """
    tri = np.asarray(vertices, float)[np.asarray(faces)]
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    d = b - a
    out = np.zeros(len(a), bool)
    chunk = max(1, int(2e6 // max(len(tri), 1)))
    for lo in range(0, len(a), chunk):
        o, dd = a[lo : lo + chunk, None, :], d[lo : lo + chunk, None, :]
        p = np.cross(dd, e2[None])
        det = np.einsum("ijk,jk->ij", p, e1)
        ok = np.abs(det) > 1e-15
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tv = o - v0[None]
        u = np.einsum("ijk,ijk->ij", tv, p) * inv
        q = np.cross(tv, e1[None])
        v = np.einsum("ijk,ijk->ij", dd, q) * inv
        t = np.einsum("ijk,jk->ij", q, e2) * inv
        hit = ok & (u >= -eps) & (v >= -eps) & (u + v <= 1 + eps) & (t > eps) & (t < 1 - eps)
        out[lo : lo + chunk] = hit.any(axis=1)
    return out


def _farthest_points(points: np.ndarray, count: int) -> np.ndarray:
    """Indices of ``count`` points spread by greedy farthest-point sampling."""
    centre = points.mean(axis=0)
    chosen = [int(np.argmax(np.linalg.norm(points - centre, axis=1)))]
    dist = np.linalg.norm(points - points[chosen[0]], axis=1)
    for _ in range(count - 1):
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(points - points[chosen[-1]], axis=1))
    return np.array(chosen)


def rays_blocked(ray, a: np.ndarray, b: np.ndarray, eps: float = 1e-9) -> np.ndarray:
    """Same test as :func:`segments_blocked` through trimesh's ray engine (embree when
    installed): a ray from a[s] towards b[s] whose first hit is closer than b[s]."""
    d = np.asarray(b, float) - np.asarray(a, float)
    length = np.linalg.norm(d, axis=1)
    out = np.zeros(len(a), bool)
    live = length > eps
    if not live.any():
        return out
    origins, dirs = np.asarray(a, float)[live], d[live] / length[live, None]
    locations, index, _ = ray.intersects_location(origins, dirs, multiple_hits=False)
    if len(index):
        dist = np.linalg.norm(locations - origins[index], axis=1)
        hit = (dist > eps) & (dist < length[live][index] - eps)
        blocked = np.zeros(len(origins), bool)
        blocked[index[hit]] = True
        out[live] = blocked
    return out


class AirMoveCost:
    """Retract along -axis by ``retract`` (m), move, approach; around the part if needed.

    Without ``obstacle`` the move is straight between the two retract points; that metric
    already satisfies the triangle inequality, so no shortest-path pass is needed.  With a
    ``trimesh.Trimesh`` obstacle, the move may also pass through waypoints on the part's
    convex hull inflated by ``clearance``; straight legs that cross a triangle are removed
    and all-pairs shortest paths come from Floyd-Warshall (up to ``fw_max`` graph nodes,
    the paper's method) or Dijkstra from every end vertex (same result, faster for large
    graphs).  Cost of the all-pairs visibility test is O(nodes² x triangles): fine at patch
    level and a few hundred strokes on a decimated mesh.
    """

    def __init__(
        self,
        retract: float = 0.05,
        obstacle=None,
        clearance: float = 0.02,
        fw_max: int = 400,
    ):
        if not np.isfinite(retract) or retract < 0:
            raise ConfigError(f"retract must be >= 0 m, got {retract}")
        self.retract = float(retract)
        self.obstacle = obstacle
        self.clearance = float(clearance)
        self.fw_max = int(fw_max)
        self.max_waypoints = 64
        self._waypoints = None
        self._ww = None

    def retract_points(self, points: np.ndarray, axes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Retract points p - r*axis, and the retract distance used per vertex (0 if no axis)."""
        ax = np.asarray(axes, float)
        known = np.all(np.isfinite(ax), axis=1)
        r = np.where(known, self.retract, 0.0)
        q = np.asarray(points, float) - r[:, None] * np.where(known[:, None], ax, 0.0)
        return q, r

    # -- obstacle helpers -------------------------------------------------------------
    def waypoints(self) -> np.ndarray:
        """Detour waypoints: convex-hull vertices pushed out along their normals.

        A finely meshed curved part has thousands of hull vertices and the visibility test
        is quadratic in them, so at most ``max_waypoints`` spread by farthest-point sampling
        are kept (the hull's extreme corners among them).
        """
        if self._waypoints is None:
            hull = self.obstacle.convex_hull
            points = hull.vertices + self.clearance * hull.vertex_normals
            if len(points) > self.max_waypoints:
                points = points[_farthest_points(points, self.max_waypoints)]
            self._waypoints = points
        return self._waypoints

    def _blocked(self, a, b):
        ray = getattr(self.obstacle, "ray", None)
        if ray is None:
            return segments_blocked(a, b, self.obstacle.vertices, self.obstacle.faces)
        return rays_blocked(ray, a, b)

    def _graph(self, q: np.ndarray) -> np.ndarray:
        """Dense visibility graph over retract points q then waypoints (inf = blocked)."""
        W = self.waypoints()
        nodes = np.vstack([q, W])
        N, nq = len(nodes), len(q)
        iu, ju = np.triu_indices(N, 1)
        keep = ~((iu >= nq) & (ju >= nq))  # waypoint-waypoint pairs are cached
        iu, ju = iu[keep], ju[keep]
        A = np.full((N, N), np.inf)
        blocked = self._blocked(nodes[iu], nodes[ju])
        w = np.linalg.norm(nodes[iu] - nodes[ju], axis=1) + 1e-12
        A[iu, ju] = np.where(blocked, np.inf, w)
        if self._ww is None:
            wi, wj = np.triu_indices(len(W), 1)
            bw = self._blocked(W[wi], W[wj])
            ww = np.full((len(W), len(W)), np.inf)
            ww[wi, wj] = np.where(bw, np.inf, np.linalg.norm(W[wi] - W[wj], axis=1) + 1e-12)
            self._ww = ww
        A[nq:, nq:] = self._ww
        return np.minimum(A, A.T)

    def matrix(self, points: np.ndarray, axes: np.ndarray) -> np.ndarray:
        q, r = self.retract_points(points, axes)
        if self.obstacle is None:
            D = cdist(q, q)
        else:
            A = self._graph(q)
            G = csgraph.csgraph_from_dense(A, null_value=np.inf)
            if len(A) <= self.fw_max:
                D = csgraph.floyd_warshall(G, directed=False)[: len(q), : len(q)]
            else:
                D = csgraph.dijkstra(G, directed=False, indices=np.arange(len(q)))[:, : len(q)]
            if not np.all(np.isfinite(D)):
                i = int(np.argmax((~np.isfinite(D)).sum(axis=1)))  # the most isolated one
                raise PlanningError(
                    f"no collision-free air move from end vertex {i} (retract point {q[i]}"
                    " m); is it inside the part?"
                )
        C = D + r[:, None] + r[None, :]
        np.fill_diagonal(C, 0.0)
        return C

    def polyline(self, p0, ax0, p1, ax1) -> np.ndarray:
        """The air move as a polyline p0 -> retract -> (detour) -> approach -> p1."""
        pts = np.array([p0, p1], float)
        axs = np.array([ax0, ax1], float)
        q, _ = self.retract_points(pts, axs)
        mid: list[np.ndarray] = []
        if self.obstacle is not None and self._blocked(q[:1], q[1:])[0]:
            A = self._graph(q)
            G = csgraph.csgraph_from_dense(A, null_value=np.inf)
            dist, pred = csgraph.dijkstra(G, directed=False, indices=0, return_predecessors=True)
            if not np.isfinite(dist[1]):
                raise PlanningError(f"no collision-free air move from {p0} to {p1}")
            nodes = np.vstack([q, self.waypoints()])
            j, chain = 1, []
            while pred[j] != 0:
                j = pred[j]
                chain.append(nodes[j])
            mid = chain[::-1]
        out = [pts[0], q[0], *mid, q[1], pts[1]]
        keep = [out[0]]
        for p in out[1:]:
            if np.linalg.norm(p - keep[-1]) > 1e-12:
                keep.append(p)
        return np.array(keep)
