"""Skinning: move a mesh's vertices with the particles simulated inside it.

Each vertex follows a weighted blend of the rigid transforms of a few nearby particles. Particle
j moves rest points by ``T_j(p) = R_j (p − x̄_j) + x_j`` with ``R_j = rot(q_j q̄_j⁻¹)`` (its rotation
since rest) — the same transform shape matching gives its cluster, so a rigid motion of the whole
graph moves every vertex rigidly, and the rest state maps every vertex onto itself (to round-off).

Weights (:meth:`SkinningWeights.compute`, once per bake) are relative to particle size, never
absolute, so they work at any scale:

- distances are measured in units of each particle's size ``s_j = (a b c)^(1/3)``:
  ``e_j = |p − x_j| / s_j``;
- the candidates are the particle nearest in that measure (``p0``) and its graph neighbours (its
  shape-matching cluster; without a graph, the nearest particles of ``p0``'s body), so a vertex
  never follows a particle across a gap or of another body;
- the ``influences`` best candidates get ``w_j ∝ exp(−(e_j² − e_min²) / falloff²)``. Subtracting
  ``e_min²`` keeps the nearest weight at 1 before normalising: every vertex gets an influence,
  also vertices far outside the graph and the loose vertices of a triangle soup, with no 0/0.

Per frame, :func:`skin_lbs` (linear blend) or :func:`skin_dqs` (dual quaternions, Kavan et al.
2007, "Skinning with Dual Quaternions": no candy-wrapper volume loss under twist) run numba kernels
over the vertices in parallel; an optional 4×4 matrix maps the result (world) to the mesh's local
coordinates in the same pass.
"""

from __future__ import annotations

import math

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import InputError
from .jit import kernel, parallel_kernel, prange

METHODS = ("lbs", "dqs")


@dataclass(frozen=True)
class SkinningSettings:
    """How vertices follow the particles.

    Attributes
    ----------
    method : "lbs" | "dqs"
        Linear blend (default) or dual quaternion skinning.
    influences : int
        Particles per vertex (>= 1).
    falloff : float
        Width of the weight kernel in units of particle size (> 0); larger is smoother.
    """

    method: str = "lbs"
    influences: int = 4
    falloff: float = 1.0

    def __post_init__(self) -> None:
        from .validate import positive, positive_int

        if self.method not in METHODS:
            raise InputError(f"skinning method = {self.method!r} is not one of {METHODS}; use 'lbs' or 'dqs'")
        object.__setattr__(self, "influences", positive_int("influences", self.influences))
        object.__setattr__(self, "falloff", positive("falloff", self.falloff, "particle sizes"))


# --------------------------------------------------------------------------- kernels
@kernel
def particle_transforms(x, q, rest_x, rest_q, rot, trans, dq):
    """Per-particle rigid transform since rest, as a matrix + translation and a dual quaternion.

    ``r = q q̄⁻¹`` (normalised, w >= 0), ``R = rot(r)``, ``t = x − R x̄``; the dual quaternion is
    ``(r, ½ (0, t) r)`` (Kavan et al. 2007, eq. 3). Fills rot (N,3,3), trans (N,3), dq (N,8).
    """
    n = x.shape[0]
    for j in range(n):
        aw, ax, ay, az = q[j, 0], q[j, 1], q[j, 2], q[j, 3]
        # conjugate of the rest orientation
        bw, bx, by, bz = rest_q[j, 0], -rest_q[j, 1], -rest_q[j, 2], -rest_q[j, 3]
        w = aw * bw - ax * bx - ay * by - az * bz
        vx = aw * bx + ax * bw + ay * bz - az * by
        vy = aw * by - ax * bz + ay * bw + az * bx
        vz = aw * bz + ax * by - ay * bx + az * bw
        norm = np.sqrt(w * w + vx * vx + vy * vy + vz * vz)
        if norm > 0.0:
            w /= norm
            vx /= norm
            vy /= norm
            vz /= norm
        else:
            w, vx, vy, vz = 1.0, 0.0, 0.0, 0.0
        if w < 0.0:
            w, vx, vy, vz = -w, -vx, -vy, -vz
        r00 = 1.0 - 2.0 * (vy * vy + vz * vz)
        r01 = 2.0 * (vx * vy - w * vz)
        r02 = 2.0 * (vx * vz + w * vy)
        r10 = 2.0 * (vx * vy + w * vz)
        r11 = 1.0 - 2.0 * (vx * vx + vz * vz)
        r12 = 2.0 * (vy * vz - w * vx)
        r20 = 2.0 * (vx * vz - w * vy)
        r21 = 2.0 * (vy * vz + w * vx)
        r22 = 1.0 - 2.0 * (vx * vx + vy * vy)
        rot[j, 0, 0], rot[j, 0, 1], rot[j, 0, 2] = r00, r01, r02
        rot[j, 1, 0], rot[j, 1, 1], rot[j, 1, 2] = r10, r11, r12
        rot[j, 2, 0], rot[j, 2, 1], rot[j, 2, 2] = r20, r21, r22
        px, py, pz = rest_x[j, 0], rest_x[j, 1], rest_x[j, 2]
        tx = x[j, 0] - (r00 * px + r01 * py + r02 * pz)
        ty = x[j, 1] - (r10 * px + r11 * py + r12 * pz)
        tz = x[j, 2] - (r20 * px + r21 * py + r22 * pz)
        trans[j, 0], trans[j, 1], trans[j, 2] = tx, ty, tz
        dq[j, 0], dq[j, 1], dq[j, 2], dq[j, 3] = w, vx, vy, vz
        # dual part ½ (0, t) ⊗ r
        dq[j, 4] = 0.5 * (-tx * vx - ty * vy - tz * vz)
        dq[j, 5] = 0.5 * (tx * w + ty * vz - tz * vy)
        dq[j, 6] = 0.5 * (-tx * vz + ty * w + tz * vx)
        dq[j, 7] = 0.5 * (tx * vy - ty * vx + tz * w)


@kernel
def _above_floors(floors, ax, ay, az):
    """The point a lifted out of every floor plane (P, 4) = (n, height) it is below."""
    for f in range(floors.shape[0]):
        d = floors[f, 0] * ax + floors[f, 1] * ay + floors[f, 2] * az - floors[f, 3]
        if d < 0.0:
            ax -= d * floors[f, 0]
            ay -= d * floors[f, 1]
            az -= d * floors[f, 2]
    return ax, ay, az


@parallel_kernel
def skin_lbs_kernel(vertices, idx, w, rot, trans, floors, to_local, out):
    """Linear blend skinning: ``p' = L · Σ_k w_k (R_k p + t_k)``; L = ``to_local`` (4×4 affine),
    the world point first lifted out of the ``floors`` (:func:`skin_lbs`)."""
    nv = vertices.shape[0]
    nk = idx.shape[1]
    for v in prange(nv):
        px, py, pz = vertices[v, 0], vertices[v, 1], vertices[v, 2]
        ax = 0.0
        ay = 0.0
        az = 0.0
        for k in range(nk):
            wk = w[v, k]
            if wk == 0.0:
                continue
            j = idx[v, k]
            ax += wk * (rot[j, 0, 0] * px + rot[j, 0, 1] * py + rot[j, 0, 2] * pz + trans[j, 0])
            ay += wk * (rot[j, 1, 0] * px + rot[j, 1, 1] * py + rot[j, 1, 2] * pz + trans[j, 1])
            az += wk * (rot[j, 2, 0] * px + rot[j, 2, 1] * py + rot[j, 2, 2] * pz + trans[j, 2])
        ax, ay, az = _above_floors(floors, ax, ay, az)
        out[v, 0] = to_local[0, 0] * ax + to_local[0, 1] * ay + to_local[0, 2] * az + to_local[0, 3]
        out[v, 1] = to_local[1, 0] * ax + to_local[1, 1] * ay + to_local[1, 2] * az + to_local[1, 3]
        out[v, 2] = to_local[2, 0] * ax + to_local[2, 1] * ay + to_local[2, 2] * az + to_local[2, 3]


@parallel_kernel
def skin_dqs_kernel(vertices, idx, w, dq, floors, to_local, out):
    """Dual quaternion skinning (Kavan et al. 2007, eq. 4 with antipodality against influence 0),
    then as :func:`skin_lbs_kernel`."""
    nv = vertices.shape[0]
    nk = idx.shape[1]
    for v in prange(nv):
        j0 = idx[v, 0]
        b0 = 0.0
        b1 = 0.0
        b2 = 0.0
        b3 = 0.0
        e0 = 0.0
        e1 = 0.0
        e2 = 0.0
        e3 = 0.0
        for k in range(nk):
            wk = w[v, k]
            if wk == 0.0:
                continue
            j = idx[v, k]
            if dq[j, 0] * dq[j0, 0] + dq[j, 1] * dq[j0, 1] + dq[j, 2] * dq[j0, 2] + dq[j, 3] * dq[j0, 3] < 0.0:
                wk = -wk
            b0 += wk * dq[j, 0]
            b1 += wk * dq[j, 1]
            b2 += wk * dq[j, 2]
            b3 += wk * dq[j, 3]
            e0 += wk * dq[j, 4]
            e1 += wk * dq[j, 5]
            e2 += wk * dq[j, 6]
            e3 += wk * dq[j, 7]
        norm = np.sqrt(b0 * b0 + b1 * b1 + b2 * b2 + b3 * b3)
        if norm > 0.0:
            b0 /= norm
            b1 /= norm
            b2 /= norm
            b3 /= norm
            e0 /= norm
            e1 /= norm
            e2 /= norm
            e3 /= norm
        else:
            b0 = 1.0
        # translation 2 · (e ⊗ b̄).xyz
        tx = 2.0 * (-e0 * b1 + e1 * b0 - e2 * b3 + e3 * b2)
        ty = 2.0 * (-e0 * b2 + e1 * b3 + e2 * b0 - e3 * b1)
        tz = 2.0 * (-e0 * b3 - e1 * b2 + e2 * b1 + e3 * b0)
        px, py, pz = vertices[v, 0], vertices[v, 1], vertices[v, 2]
        # rotate p by the unit quaternion b: p + 2 b_v × (b_v × p + b_w p)
        cx = b2 * pz - b3 * py + b0 * px
        cy = b3 * px - b1 * pz + b0 * py
        cz = b1 * py - b2 * px + b0 * pz
        ax = px + 2.0 * (b2 * cz - b3 * cy) + tx
        ay = py + 2.0 * (b3 * cx - b1 * cz) + ty
        az = pz + 2.0 * (b1 * cy - b2 * cx) + tz
        ax, ay, az = _above_floors(floors, ax, ay, az)
        out[v, 0] = to_local[0, 0] * ax + to_local[0, 1] * ay + to_local[0, 2] * az + to_local[0, 3]
        out[v, 1] = to_local[1, 0] * ax + to_local[1, 1] * ay + to_local[1, 2] * az + to_local[1, 3]
        out[v, 2] = to_local[2, 0] * ax + to_local[2, 1] * ay + to_local[2, 2] * az + to_local[2, 3]


# --------------------------------------------------------------------------- weights
@dataclass(eq=False)
class SkinningWeights:
    """Influences of particles on vertices, computed once per bake.

    Attributes
    ----------
    rest_vertices : (V, 3) float64
        Vertices at rest, in the space the particles live in (world), metres.
    indices : (V, K) int64
        Influencing particles, heaviest first (padding repeats column 0 with weight 0).
    weights : (V, K) float64
        Normalised weights (each row sums to 1).
    rest_x : (N, 3) float64, rest_q : (N, 4) float64
        Particle rest centres and orientations (w, x, y, z).
    """

    rest_vertices: np.ndarray
    indices: np.ndarray
    weights: np.ndarray
    rest_x: np.ndarray
    rest_q: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def vertex_count(self) -> int:
        return int(self.rest_vertices.shape[0])

    @property
    def particle_count(self) -> int:
        return int(self.rest_x.shape[0])

    @classmethod
    def from_graph(cls, rest_vertices: np.ndarray, graph, **kwargs) -> "SkinningWeights":
        """:meth:`compute` with the centres, orientations, radii and neighbours of a ParticleGraph."""
        return cls.compute(
            rest_vertices, graph.x, graph.q, graph.radii,
            nbr_ptr=graph.nbr_ptr, nbr_idx=graph.nbr_idx, body=graph.body, **kwargs,
        )

    @classmethod
    def compute(
        cls,
        rest_vertices: np.ndarray,
        graph_x: np.ndarray,
        graph_q: np.ndarray,
        graph_radii: np.ndarray,
        *,
        nbr_ptr: np.ndarray | None = None,
        nbr_idx: np.ndarray | None = None,
        body: np.ndarray | None = None,
        influences: int = 4,
        falloff: float = 1.0,
    ) -> "SkinningWeights":
        """Weights of every vertex (see the module docstring for the rule).

        Parameters
        ----------
        rest_vertices : (V, 3)
            Vertices at rest in the particles' space.
        graph_x, graph_q, graph_radii : (N, 3), (N, 4), (N, 3)
            Particle rest centres, orientations and semi-axes.
        nbr_ptr, nbr_idx : CSR neighbour lists, optional
            Restrict candidates to the nearest particle's cluster.
        body : (N,) int, optional
            Body of each particle; without neighbour lists, candidates share ``p0``'s body.
        influences : int
            Particles per vertex (K >= 1).
        falloff : float
            Width of the weight kernel in units of particle size (> 0).
        """
        from scipy.spatial import cKDTree

        verts = np.ascontiguousarray(rest_vertices, dtype=np.float64)
        px = np.ascontiguousarray(graph_x, dtype=np.float64)
        pq = np.ascontiguousarray(graph_q, dtype=np.float64)
        radii = np.asarray(graph_radii, dtype=np.float64)
        if verts.ndim != 2 or verts.shape[1] != 3 or verts.shape[0] < 1:
            raise InputError(f"skinning: vertices have shape {verts.shape}; expected (V, 3) with V >= 1")
        if not np.all(np.isfinite(verts)):
            raise InputError("skinning: vertex coordinates must be finite")
        n = px.shape[0]
        if px.shape != (n, 3) or pq.shape != (n, 4) or radii.shape != (n, 3) or n < 1:
            raise InputError(
                f"skinning: particle arrays have shapes x {px.shape}, q {pq.shape}, radii {radii.shape}; "
                f"expected (N, 3), (N, 4), (N, 3)"
            )
        if isinstance(influences, bool) or int(influences) != influences or influences < 1:
            raise InputError(f"skinning: influences = {influences!r} must be a whole number >= 1")
        if not (np.isfinite(falloff) and falloff > 0):
            raise InputError(f"skinning: falloff = {falloff!r} must be > 0 (in particle sizes)")
        if np.any(radii <= 0):
            raise InputError("skinning: particle radii must be > 0")
        kmax = int(influences)
        size = np.cbrt(np.prod(radii, axis=1))

        # candidates: p0's cluster (itself + its neighbours), or p0's body among the nearest
        cluster = None
        if nbr_ptr is not None and nbr_idx is not None:
            ptr = np.asarray(nbr_ptr, dtype=np.int64)
            nidx = np.asarray(nbr_idx, dtype=np.int64)
            deg = np.diff(ptr)
            width = int(deg.max()) + 1 if n else 1
            cluster = np.full((n, width), -1, dtype=np.int64)
            cluster[:, 0] = np.arange(n)
            rows = np.repeat(np.arange(n), deg)
            cluster[rows, np.arange(nidx.shape[0]) - ptr[rows] + 1] = nidx
        body_arr = None if body is None else np.asarray(body, dtype=np.int64)
        tree = cKDTree(px)
        idx_parts, w_parts = [], []
        for start in range(0, verts.shape[0], _CHUNK):  # bounded temporaries for huge meshes
            i_c, w_c = _chunk_weights(verts[start:start + _CHUNK], px, size, tree, cluster, body_arr,
                                      kmax, float(falloff))
            idx_parts.append(i_c)
            w_parts.append(w_c)
        best_i = np.concatenate(idx_parts)
        w = np.concatenate(w_parts)
        return cls(
            rest_vertices=verts,
            indices=np.ascontiguousarray(best_i, dtype=np.int64),
            weights=np.ascontiguousarray(w, dtype=np.float64),
            rest_x=px.copy(),
            rest_q=pq.copy(),
            meta={"influences": kmax, "falloff": float(falloff), "size_unit": "cbrt(a*b*c)"},
        )


_CHUNK = 1 << 16


def restrict_to_pieces(weights: SkinningWeights, piece: np.ndarray) -> SkinningWeights:
    """``weights`` with every vertex bound to one piece of a fractured body (:mod:`.solver.fracture`).

    ``piece`` (N,) int is the piece (body label) of each particle. Each vertex keeps only its
    influences in the piece that holds most of its weight (ties: the piece of its heaviest
    influence), renormalised, heaviest first, so no vertex is stretched between two pieces: a
    face whose vertices went to different pieces spans the crack (it stretches across the gap).
    """
    idx, w = weights.indices, weights.weights
    nv = idx.shape[0]
    rows = np.arange(nv)[:, None]
    p = np.asarray(piece, dtype=np.int64)[idx]                     # (V, K) piece of each influence
    same = p[:, :, None] == p[:, None, :]                          # (V, K, K)
    held = (w[:, None, :] * same).sum(axis=2)                      # (V, K) weight of its piece
    best = np.argmax(held, axis=1)                                 # first maximum: heaviest first
    keep = p == p[np.arange(nv), best][:, None]
    w2 = np.where(keep, w, 0.0)
    cut = np.any(~keep & (w > 0.0), axis=1)  # rows wholly in one piece keep their bits
    w2[cut] /= w2[cut].sum(axis=1, keepdims=True)
    order = np.argsort(-w2, axis=1, kind="stable")
    w2 = w2[rows, order]
    i2 = idx[rows, order]
    i2 = np.where(w2 > 0.0, i2, i2[:, :1])
    return SkinningWeights(weights.rest_vertices, np.ascontiguousarray(i2),
                           np.ascontiguousarray(w2), weights.rest_x, weights.rest_q,
                           {**weights.meta, "pieces": int(np.unique(p).size)})


def _chunk_weights(verts, px, size, tree, cluster, body, kmax: int, falloff: float):
    """Indices and weights of one chunk of vertices (see :meth:`SkinningWeights.compute`)."""
    n = px.shape[0]
    nv = verts.shape[0]
    # 1. nearest particle in size units, among the Euclidean-nearest centres
    k0 = min(n, max(16, 2 * kmax))
    _, near = tree.query(verts, k=k0)
    near = np.asarray(near, dtype=np.int64).reshape(nv, k0)
    e_near = np.linalg.norm(verts[:, None, :] - px[near], axis=2) / size[near]
    p0 = near[np.arange(nv), np.argmin(e_near, axis=1)]
    # 2. candidates
    if cluster is not None:
        cand = cluster[p0]
    else:
        cand = near.copy()
        if body is not None:
            cand[body[cand] != body[p0][:, None]] = -1
    valid = cand >= 0
    safe = np.where(valid, cand, p0[:, None])
    e = np.linalg.norm(verts[:, None, :] - px[safe], axis=2) / size[safe]
    e = np.where(valid, e, np.inf)
    # 3. the K best, weights relative to the nearest (no underflow to 0/0 far away)
    k = min(kmax, cand.shape[1])
    order = np.argsort(e, axis=1, kind="stable")[:, :k]
    rows = np.arange(nv)[:, None]
    best_e = e[rows, order]
    best_i = safe[rows, order]
    emin = best_e[:, :1]
    with np.errstate(invalid="ignore"):
        w = np.exp(-(best_e * best_e - emin * emin) / (falloff * falloff))
    w = np.where(np.isfinite(best_e), w, 0.0)
    w /= w.sum(axis=1, keepdims=True)
    # heaviest first (DQS aligns hemispheres against column 0); padding points at column 0
    order_w = np.argsort(-w, axis=1, kind="stable")
    w = w[rows, order_w]
    best_i = best_i[rows, order_w]
    best_i = np.where(w > 0.0, best_i, best_i[:, :1])
    if k < kmax:
        pad = kmax - k
        w = np.concatenate([w, np.zeros((nv, pad))], axis=1)
        best_i = np.concatenate([best_i, np.repeat(best_i[:, :1], pad, axis=1)], axis=1)
    return best_i, w


@kernel
def lift_whole_kernel(out, to_world, to_local, floors):
    """Moves every vertex of ``out`` (local coordinates: ``to_world`` maps them to the world,
    ``to_local`` back) by one world translation along each floor's normal that lifts the lowest
    one onto it: a rigid body's mesh stays a rigid motion of itself."""
    nv = out.shape[0]
    for f in range(floors.shape[0]):
        nx, ny, nz, height = floors[f, 0], floors[f, 1], floors[f, 2], floors[f, 3]
        lowest = math.inf
        for v in range(nv):
            px, py, pz = out[v, 0], out[v, 1], out[v, 2]
            wx = to_world[0, 0] * px + to_world[0, 1] * py + to_world[0, 2] * pz + to_world[0, 3]
            wy = to_world[1, 0] * px + to_world[1, 1] * py + to_world[1, 2] * pz + to_world[1, 3]
            wz = to_world[2, 0] * px + to_world[2, 1] * py + to_world[2, 2] * pz + to_world[2, 3]
            lowest = min(lowest, nx * wx + ny * wy + nz * wz - height)
        if not lowest < 0.0:
            continue
        sx, sy, sz = -lowest * nx, -lowest * ny, -lowest * nz
        lx = to_local[0, 0] * sx + to_local[0, 1] * sy + to_local[0, 2] * sz
        ly = to_local[1, 0] * sx + to_local[1, 1] * sy + to_local[1, 2] * sz
        lz = to_local[2, 0] * sx + to_local[2, 1] * sy + to_local[2, 2] * sz
        for v in range(nv):
            out[v, 0] += lx
            out[v, 1] += ly
            out[v, 2] += lz


# --------------------------------------------------------------------------- per frame
def _floors(floors) -> np.ndarray:
    if floors is None:
        return np.zeros((0, 4))
    arr = np.ascontiguousarray(floors, dtype=np.float64).reshape(-1, 4)
    if not np.all(np.isfinite(arr)):
        raise InputError("skinning: floors must be finite (nx, ny, nz, height) rows")
    return arr


def _prepare(weights: SkinningWeights, x: np.ndarray, q: np.ndarray, to_local, out):
    x = np.ascontiguousarray(x, dtype=np.float64)
    q = np.ascontiguousarray(q, dtype=np.float64)
    n = weights.particle_count
    if x.shape != (n, 3) or q.shape != (n, 4):
        raise InputError(
            f"skinning: particle frame has shapes x {x.shape}, q {q.shape}; the weights were made "
            f"for {n} particles"
        )
    mat = np.eye(4) if to_local is None else np.ascontiguousarray(to_local, dtype=np.float64)
    if mat.shape != (4, 4):
        raise InputError(f"skinning: to_local must be a 4×4 matrix, got shape {mat.shape}")
    if out is None:
        out = np.empty((weights.vertex_count, 3), dtype=np.float64)
    elif out.shape != (weights.vertex_count, 3) or out.dtype not in (np.float64, np.float32):
        raise InputError(f"skinning: out must be ({weights.vertex_count}, 3) float32/float64")
    rot = np.empty((n, 3, 3))
    trans = np.empty((n, 3))
    dq = np.empty((n, 8))
    particle_transforms(x, q, weights.rest_x, weights.rest_q, rot, trans, dq)
    return mat, out, rot, trans, dq


def skin_lbs(
    weights: SkinningWeights,
    x: np.ndarray,
    q: np.ndarray,
    *,
    to_local: np.ndarray | None = None,
    out: np.ndarray | None = None,
    floors: np.ndarray | None = None,
    whole: bool = False,
) -> np.ndarray:
    """Linear blend skinning of one frame.

    Parameters
    ----------
    weights : SkinningWeights
    x, q : (N, 3), (N, 4)
        Particle centres and orientations (w, x, y, z) of this frame.
    to_local : (4, 4), optional
        Affine map applied to the result (e.g. the inverse of the object's world matrix).
    out : (V, 3) float64 or float32, optional
        Output buffer (reused across frames to avoid allocations).
    floors : (P, 4), optional
        Static planes (unit normal, height) the vertices are kept above: the ground the body
        rests on. The particles' ellipsoids rest on it, but they touch the mesh's faces only at
        points: between those the surface lies up to a dimple's depth outside them (a few
        percent of a particle), and a vertex there would sink that far into the ground.
    whole : bool
        Lift the mesh as a whole, by one translation, instead of each vertex (a rigid body: its
        mesh stays a rigid motion of itself).

    Returns
    -------
    (V, 3) vertex positions.
    """
    mat, out, rot, trans, _ = _prepare(weights, x, q, to_local, out)
    planes = _floors(floors)
    skin_lbs_kernel(weights.rest_vertices, weights.indices, weights.weights, rot, trans,
                    planes[:0] if whole else planes, mat, out)
    return _lift_whole(out, mat, planes) if whole else out


def _lift_whole(out: np.ndarray, to_local: np.ndarray, floors: np.ndarray) -> np.ndarray:
    if floors.shape[0]:
        lift_whole_kernel(out, np.linalg.inv(to_local), to_local, floors)
    return out


def skin_dqs(
    weights: SkinningWeights,
    x: np.ndarray,
    q: np.ndarray,
    *,
    to_local: np.ndarray | None = None,
    out: np.ndarray | None = None,
    floors: np.ndarray | None = None,
    whole: bool = False,
) -> np.ndarray:
    """Dual quaternion skinning of one frame (same arguments as :func:`skin_lbs`)."""
    mat, out, _, _, dq = _prepare(weights, x, q, to_local, out)
    planes = _floors(floors)
    skin_dqs_kernel(weights.rest_vertices, weights.indices, weights.weights, dq,
                    planes[:0] if whole else planes, mat, out)
    return _lift_whole(out, mat, planes) if whole else out


def skin(method: str, weights: SkinningWeights, x, q, **kwargs) -> np.ndarray:
    """Dispatch on ``method`` ("lbs" or "dqs")."""
    if method == "lbs":
        return skin_lbs(weights, x, q, **kwargs)
    if method == "dqs":
        return skin_dqs(weights, x, q, **kwargs)
    raise InputError(f"skinning method {method!r} is not one of {METHODS}; use 'lbs' or 'dqs'")
