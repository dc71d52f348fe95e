"""Inside test: fast generalized winding numbers over a triangle BVH.

The winding number w(p) = (1/4π) Σ_f Ω_f(p) sums the signed solid angles of all triangles
(Jacobson, Kavan, Sorkine-Hornung 2013, "Robust Inside-Outside Segmentation using Generalized
Winding Numbers"). It is 1 inside a closed outward-oriented surface, 0 outside, and degrades
gracefully on holes, non-manifold edges and unwelded soups, which ray parity does not. |w| is
used so inverted meshes work, and overlapping parts (w = 2) count as inside.

Speed comes from the hierarchy of Barill et al. 2018 ("Fast Winding Numbers for Soups and
Clouds"): a cluster of triangles far from p (distance > ``beta`` × its radius) is replaced by
its first-order (dipole) term Ω ≈ (c − p)·N / |c − p|³ with N = Σ area vectors. Near
triangles use the exact Van Oosterom–Strackee solid angle. Each query point is independent, so
the parallel driver is deterministic.
"""

from __future__ import annotations

import numpy as np

from ..jit import kernel, parallel_kernel, prange

LEAF_SIZE = 8
#: Far-field acceptance ratio (distance / cluster radius), passed to the kernels.
BETA = 2.0


@kernel
def _build_bvh(tri: np.ndarray, leaf_size: int):
    """Median-split BVH over triangles.

    Parameters
    ----------
    tri : (F, 3, 3) float64
        Triangle corners.
    leaf_size : int
        Most triangles per leaf.

    Returns
    -------
    perm : (F,) int64
        Triangle order; node k owns perm[start[k]:end[k]].
    start, end, left, right : (K,) int64
        Node ranges and children (-1 for leaves). Parents precede children.
    """
    n = tri.shape[0]
    cen = np.empty((n, 3))
    for f in range(n):
        for a in range(3):
            cen[f, a] = (tri[f, 0, a] + tri[f, 1, a] + tri[f, 2, a]) / 3.0
    perm = np.arange(n)
    cap = 2 * n + 1
    start = np.empty(cap, np.int64)
    end = np.empty(cap, np.int64)
    left = np.full(cap, -1, np.int64)
    right = np.full(cap, -1, np.int64)
    start[0] = 0
    end[0] = n
    count = 1
    stack = np.empty(128, np.int64)
    stack[0] = 0
    top = 1
    while top > 0:
        top -= 1
        k = stack[top]
        s = start[k]
        e = end[k]
        if e - s <= leaf_size:
            continue
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        for t in range(s, e):
            for a in range(3):
                c = cen[perm[t], a]
                lo[a] = min(lo[a], c)
                hi[a] = max(hi[a], c)
        axis = 0
        if hi[1] - lo[1] > hi[axis] - lo[axis]:
            axis = 1
        if hi[2] - lo[2] > hi[axis] - lo[axis]:
            axis = 2
        seg = perm[s:e].copy()
        keys = np.empty(e - s)
        for t in range(e - s):
            keys[t] = cen[seg[t], axis]
        order = np.argsort(keys, kind="mergesort")
        for t in range(e - s):
            perm[s + t] = seg[order[t]]
        mid = (s + e) // 2
        for child, cs, ce in ((0, s, mid), (1, mid, e)):
            start[count] = cs
            end[count] = ce
            if child == 0:
                left[k] = count
            else:
                right[k] = count
            stack[top] = count
            top += 1
            count += 1
    return perm, start[:count].copy(), end[:count].copy(), left[:count].copy(), right[:count].copy()


@kernel
def _node_moments(tri, perm, start, end, left, right):
    """Area vector N (K, 3), area-weighted centre (K, 3) and bounding radius (K,) per node."""
    k_count = start.shape[0]
    normal = np.zeros((k_count, 3))
    centre = np.zeros((k_count, 3))
    area = np.zeros(k_count)
    radius = np.zeros(k_count)
    for k in range(k_count - 1, -1, -1):
        if left[k] < 0:
            for t in range(start[k], end[k]):
                f = perm[t]
                e1x = tri[f, 1, 0] - tri[f, 0, 0]
                e1y = tri[f, 1, 1] - tri[f, 0, 1]
                e1z = tri[f, 1, 2] - tri[f, 0, 2]
                e2x = tri[f, 2, 0] - tri[f, 0, 0]
                e2y = tri[f, 2, 1] - tri[f, 0, 1]
                e2z = tri[f, 2, 2] - tri[f, 0, 2]
                nx = 0.5 * (e1y * e2z - e1z * e2y)
                ny = 0.5 * (e1z * e2x - e1x * e2z)
                nz = 0.5 * (e1x * e2y - e1y * e2x)
                a = np.sqrt(nx * nx + ny * ny + nz * nz)
                normal[k, 0] += nx
                normal[k, 1] += ny
                normal[k, 2] += nz
                area[k] += a
                for d in range(3):
                    centre[k, d] += a * (tri[f, 0, d] + tri[f, 1, d] + tri[f, 2, d]) / 3.0
            if area[k] > 0.0:
                for d in range(3):
                    centre[k, d] /= area[k]
            else:
                for d in range(3):
                    centre[k, d] = tri[perm[start[k]], 0, d]
            r = 0.0
            for t in range(start[k], end[k]):
                f = perm[t]
                for c in range(3):
                    dx = tri[f, c, 0] - centre[k, 0]
                    dy = tri[f, c, 1] - centre[k, 1]
                    dz = tri[f, c, 2] - centre[k, 2]
                    r = max(r, np.sqrt(dx * dx + dy * dy + dz * dz))
            radius[k] = r
        else:
            a = left[k]
            b = right[k]
            area[k] = area[a] + area[b]
            for d in range(3):
                normal[k, d] = normal[a, d] + normal[b, d]
                if area[k] > 0.0:
                    centre[k, d] = (area[a] * centre[a, d] + area[b] * centre[b, d]) / area[k]
                else:
                    centre[k, d] = 0.5 * (centre[a, d] + centre[b, d])
            r = 0.0
            for c in (a, b):
                dx = centre[c, 0] - centre[k, 0]
                dy = centre[c, 1] - centre[k, 1]
                dz = centre[c, 2] - centre[k, 2]
                r = max(r, np.sqrt(dx * dx + dy * dy + dz * dz) + radius[c])
            radius[k] = r
    return normal, centre, radius


@kernel
def _solid_angle(tri, f, px, py, pz):
    """Signed solid angle of triangle f seen from p (Van Oosterom & Strackee 1983)."""
    ax = tri[f, 0, 0] - px
    ay = tri[f, 0, 1] - py
    az = tri[f, 0, 2] - pz
    bx = tri[f, 1, 0] - px
    by = tri[f, 1, 1] - py
    bz = tri[f, 1, 2] - pz
    cx = tri[f, 2, 0] - px
    cy = tri[f, 2, 1] - py
    cz = tri[f, 2, 2] - pz
    la = np.sqrt(ax * ax + ay * ay + az * az)
    lb = np.sqrt(bx * bx + by * by + bz * bz)
    lc = np.sqrt(cx * cx + cy * cy + cz * cz)
    det = ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx)
    den = (la * lb * lc + (ax * bx + ay * by + az * bz) * lc
           + (bx * cx + by * cy + bz * cz) * la + (cx * ax + cy * ay + cz * az) * lb)
    return 2.0 * np.arctan2(det, den)


@kernel
def _winding_one(tri, perm, start, end, left, right, normal, centre, radius, beta,
                 px, py, pz, stack):
    total = 0.0
    stack[0] = 0
    top = 1
    while top > 0:
        top -= 1
        k = stack[top]
        dx = centre[k, 0] - px
        dy = centre[k, 1] - py
        dz = centre[k, 2] - pz
        d2 = dx * dx + dy * dy + dz * dz
        rb = beta * radius[k]
        if d2 > rb * rb:
            d = np.sqrt(d2)
            total += (dx * normal[k, 0] + dy * normal[k, 1] + dz * normal[k, 2]) / (d2 * d)
        elif left[k] < 0:
            for t in range(start[k], end[k]):
                total += _solid_angle(tri, perm[t], px, py, pz)
        else:
            stack[top] = right[k]
            stack[top + 1] = left[k]
            top += 2
    return total / (4.0 * np.pi)


@parallel_kernel
def _winding_many(tri, perm, start, end, left, right, normal, centre, radius, beta, points):
    """Winding number of each of the (P, 3) points; chunks keep one traversal stack each."""
    n = points.shape[0]
    out = np.empty(n)
    chunk = 256
    n_chunks = (n + chunk - 1) // chunk
    for c in prange(n_chunks):
        stack = np.empty(256, np.int64)
        for i in range(c * chunk, min(n, (c + 1) * chunk)):
            out[i] = _winding_one(tri, perm, start, end, left, right, normal, centre, radius,
                                  beta, points[i, 0], points[i, 1], points[i, 2], stack)
    return out


class WindingField:
    """Generalized winding number of a triangle soup, with a BVH built once.

    Parameters
    ----------
    vertices : (V, 3) float64
    faces : (F, 3) int64
        Degenerate (zero-area) triangles may be present; they contribute nothing.
    beta : float
        Far-field acceptance ratio; larger is slower and more accurate.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, beta: float = BETA) -> None:
        self.tri = np.ascontiguousarray(np.asarray(vertices, np.float64)[np.asarray(faces)])
        self.beta = float(beta)
        perm, start, end, left, right = _build_bvh(self.tri, LEAF_SIZE)
        normal, centre, radius = _node_moments(self.tri, perm, start, end, left, right)
        self._bvh = (perm, start, end, left, right, normal, centre, radius)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(P,) float64 winding numbers of the (P, 3) points."""
        pts = np.ascontiguousarray(np.asarray(points, np.float64).reshape(-1, 3))
        if pts.shape[0] == 0:
            return np.zeros(0)
        return _winding_many(self.tri, *self._bvh, self.beta, pts)

    def inside(self, points: np.ndarray) -> np.ndarray:
        """(P,) bool: |w| > 0.5 (inside, also for inverted or overlapping parts)."""
        return np.abs(self(points)) > 0.5


def winding_numbers_exact(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Slow O(P·F) numpy reference for tests: the exact sum over all triangles."""
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)]
    out = np.empty(len(points))
    for i, p in enumerate(np.asarray(points, np.float64)):
        a, b, c = tri[:, 0] - p, tri[:, 1] - p, tri[:, 2] - p
        la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
        det = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ij,ij->i", a, b) * lc + np.einsum("ij,ij->i", b, c) * la
               + np.einsum("ij,ij->i", c, a) * lb)
        out[i] = np.sum(2.0 * np.arctan2(det, den)) / (4.0 * np.pi)
    return out
