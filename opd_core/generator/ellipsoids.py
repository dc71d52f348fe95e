"""Ellipsoids fitted to each particle's Voronoi cell by matching second moments.

A solid ellipsoid with semi-axes (a, b, c) has covariance R diag(a², b², c²) Rᵀ / 5, the same
second moment the oriented-particles method adds to its moment matrix (Müller & Chentanez 2011,
eq. 9). Each particle's cell (the dense samples nearest to it) is clipped by the surface, so a
cell in a thin part is flat and so is its ellipsoid: radii = √(5 λ) for the eigenvalues λ of
the cell's covariance (times :data:`COVER_SCALE`), orientation = its eigenvectors (a
right-handed frame).

Moment matching makes a cell's ellipsoid reach past the cell (a cube cell of half-width a gets
semi-axes 1.37 a), so the cells along the mesh surface poke through it by different amounts:
a flat face becomes a bumpy layer of ellipsoids, a box lands on its lowest bump and tips, and
contact normals between two bodies tilt. :func:`tangent_to_surface` therefore flattens each
surface cell's ellipsoid along the surface normal until it no longer crosses the tangent plane
of any surface point the cell owns: a flat face's ellipsoids all touch its plane.
"""

from __future__ import annotations

import numpy as np

#: Moment-matched ellipsoids of neighbouring cells leave the cells' corners uncovered (about
#: 9 % of a centroidal Voronoi tessellation's volume); scaling every axis by the same factor
#: closes most of those gaps and keeps flat cells flat (an isotropic pad would thicken them).
COVER_SCALE = 1.06
#: Smallest semi-axis as a fraction of the largest, for volume particles.
MIN_AXIS_RATIO = 0.1
#: Thickness semi-axis of an open-sheet particle, as a fraction of √(a·b) of its in-plane axes.
SHEET_THICKNESS_RATIO = 0.2


def cell_covariances(samples: np.ndarray, label: np.ndarray, centres: np.ndarray,
                     sample_variance: float) -> tuple[np.ndarray, np.ndarray]:
    """Covariance of each cell's samples about its centre.

    Parameters
    ----------
    samples : (M, 3) float64
    label : (M,) int64
        Cell of each sample, 0..K-1.
    centres : (K, 3) float64
    sample_variance : float
        Variance each sample stands for along every axis (s²/12 for a jittered grid cell of
        edge s; 0 for surface samples).

    Returns
    -------
    cov : (K, 3, 3) float64
    count : (K,) int64
        Samples per cell.
    """
    k = centres.shape[0]
    count = np.bincount(label, minlength=k)
    d = samples - centres[label]
    cov = np.empty((k, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            s = np.bincount(label, weights=d[:, a] * d[:, b], minlength=k) / np.maximum(count, 1)
            cov[:, a, b] = s
            cov[:, b, a] = s
    cov[:, [0, 1, 2], [0, 1, 2]] += sample_variance
    return cov, count


def fit_ellipsoids(cov: np.ndarray, max_radius: float, min_ratio: float = MIN_AXIS_RATIO,
                   sheet: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Moment-matched ellipsoids.

    Parameters
    ----------
    cov : (K, 3, 3) float64
        Cell covariances.
    max_radius : float
        Upper clamp of every semi-axis.
    min_ratio : float
        Lower clamp of every semi-axis relative to the particle's largest.
    sheet : bool
        Open-sheet particles: the smallest axis (the sheet normal) gets the fixed
        :data:`SHEET_THICKNESS_RATIO` thickness.

    Returns
    -------
    radii : (K, 3) float64
        Semi-axes, largest first.
    rot : (K, 3, 3) float64
        Right-handed rotations; column j is the direction of semi-axis j.
    """
    lam, vec = np.linalg.eigh(cov)  # ascending
    lam = lam[:, ::-1]
    vec = vec[:, :, ::-1].copy()
    radii = COVER_SCALE * np.sqrt(5.0 * np.maximum(lam, 0.0))
    radii = np.minimum(radii, max_radius)
    if sheet:
        radii[:, 2] = SHEET_THICKNESS_RATIO * np.sqrt(radii[:, 0] * radii[:, 1])
    floor = np.maximum(min_ratio * radii[:, :1], 1e-9 * max_radius)
    radii = np.maximum(radii, floor)
    det = np.linalg.det(vec)
    vec[det < 0, :, 2] *= -1.0
    return radii, vec


#: Sweeps over each particle's surface points in :func:`tangent_to_surface` (a flattening
#: along one normal can push the ellipsoid a little past another's plane; three sweeps leave
#: less than 1e-3 of the overshoot).
TANGENT_SWEEPS = 3
#: Largest factor by which a surface cell's reach grows towards the surface (a cell that
#: owns only a sliver of it is not stretched across the gap).
MAX_GROWTH = 1.5


def _outward(x: np.ndarray, points: np.ndarray, normals: np.ndarray, owner: np.ndarray) -> np.ndarray:
    """(P, 3) the points' face normals, each turned away from its owner's centre (meshes may
    have faces of either orientation)."""
    side = np.where(np.einsum("pi,pi->p", points - x[owner], normals) < 0.0, -1.0, 1.0)
    return normals * side[:, None]


def tangent_to_surface(x: np.ndarray, radii: np.ndarray, rot: np.ndarray, points: np.ndarray,
                       normals: np.ndarray, owner: np.ndarray,
                       max_radius: float = np.inf,
                       min_ratio: float = MIN_AXIS_RATIO) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flatten ellipsoids so that none crosses the tangent planes of the surface points it owns.

    An ellipsoid with shape matrix A = R diag(r²) Rᵀ reaches h(n) = √(nᵀ A n) along a unit
    direction n. Owning surface point p with outward normal n at distance o = n·(p − x) from
    the centre, it must have h(n) <= o; and a cell short of the surface everywhere grows out to
    the plane with the least room (by at most :data:`MAX_GROWTH`). Either way the ellipsoid is
    scaled along n by α = (h + o) / (2 h) about its inner extreme x − h n (an affine map, so it
    stays an ellipsoid: A ← S A S with S = I + (α − 1) n nᵀ, and the centre moves by (o − h)/2
    along n): it then reaches exactly to the plane, keeps the inside it covered, and keeps its
    width across n, so a flat face's ellipsoids all touch its plane. (The generator's clamps,
    ``max_radius`` and ``min_ratio``, come last; an axis raised to ``min_ratio`` can cross the
    plane again by a little.)

    Parameters
    ----------
    x : (K, 3) float64
        Centres.
    radii : (K, 3) float64
        Semi-axes, largest first.
    rot : (K, 3, 3) float64
        Columns = semi-axis directions.
    points : (P, 3) float64
        Surface points.
    normals : (P, 3) float64
        Unit normals of the points' faces (either sign: each is turned away from its owner).
    owner : (P,) int64
        Particle each point belongs to (its nearest centre), 0..K-1.
    max_radius : float
        Upper clamp of every semi-axis (growth must not exceed the generator's).
    min_ratio : float
        Lower clamp of every semi-axis relative to the particle's largest.

    Returns
    -------
    x : (K, 3) float64
        Centres (moved inward where an ellipsoid was flattened).
    radii : (K, 3) float64
        Semi-axes, largest first.
    rot : (K, 3, 3) float64
        Right-handed rotations.
    """
    x = x.copy()
    shape = np.einsum("kij,kj,klj->kil", rot, radii**2, rot)
    n = _outward(x, points, normals, owner)
    order = np.argsort(owner, kind="stable")
    owner_sorted = owner[order]
    rank = np.empty(owner.shape[0], np.int64)
    rank[order] = np.arange(owner.shape[0]) - np.searchsorted(owner_sorted, owner_sorted, side="left")
    # the points of rank r (each particle's r-th), ascending: one stable sort, not a scan per rank
    by_rank_order = np.argsort(rank, kind="stable")
    bounds = np.searchsorted(rank[by_rank_order], np.arange(int(rank.max()) + 2)) if owner.size else []
    by_rank = [by_rank_order[bounds[r]:bounds[r + 1]] for r in range(len(bounds) - 1)]
    eye = np.eye(3)
    touched = np.zeros(x.shape[0], bool)

    def scale_along(k, nk, h, o):
        # about the inner extreme x − h n, so that the ellipsoid reaches o along n
        alpha = 0.5 * (h + o) / h
        s = eye + (alpha - 1.0)[:, None, None] * nk[:, :, None] * nk[:, None, :]
        shape[k] = s @ shape[k] @ s
        x[k] += (0.5 * (o - h))[:, None] * nk
        touched[k] = True

    def reach(pick):
        k, nk = owner[pick], n[pick]
        o = np.einsum("pi,pi->p", points[pick] - x[k], nk)
        h = np.sqrt(np.maximum(np.einsum("pi,pij,pj->p", nk, shape[k], nk), 0.0))
        return k, nk, h, o

    def flatten():
        for _ in range(TANGENT_SWEEPS):
            # one surface point of each particle at a time: a particle's points are applied in
            # order, and different particles' points never touch the same matrix
            for pick in by_rank:
                k, nk, h, o = reach(pick)
                over = (h > o) & (o > 0.0)
                if over.any():
                    scale_along(k[over], nk[over], h[over], o[over])

    flatten()
    # cells that fall short of the surface everywhere grow out to their nearest plane (the
    # one with the least room, o/h), then are flattened again where that made them cross
    # another: a face's cells all touch it
    if owner.size:
        k, nk, h, o = reach(np.arange(owner.size))
        room = np.where(o > 0.0, o / np.maximum(h, 1e-300), np.inf)
        best = np.full(x.shape[0], np.inf)
        np.minimum.at(best, owner, room)
        first = np.full(x.shape[0], owner.size, np.int64)
        hit = np.flatnonzero((room == best[owner]) & np.isfinite(room))
        np.minimum.at(first, owner[hit], hit)  # (the first such point of each particle)
        grow = np.flatnonzero((first < owner.size) & ~touched & (best > 1.0) & (best < np.inf))
        if grow.size:
            pick = first[grow]
            scale_along(owner[pick], nk[pick], h[pick], np.minimum(o[pick], MAX_GROWTH * h[pick]))
            flatten()
    out_r, out_rot = radii.copy(), rot.copy()
    if touched.any():
        lam, vec = np.linalg.eigh(shape[touched])  # ascending
        r = np.sqrt(np.maximum(lam[:, ::-1], 0.0))
        vec = vec[:, :, ::-1].copy()
        # the generator's clamps (a clamped axis may cross the plane again, by little)
        r = np.minimum(r, max_radius)
        r = np.maximum(r, np.maximum(min_ratio * r[:, :1], 1e-9 * radii[touched, :1]))
        vec[np.linalg.det(vec) < 0, :, 2] *= -1.0
        out_r[touched], out_rot[touched] = r, vec
    return x, out_r, out_rot


#: A surface cell gets a face normal when all its surface points' normals lie within this
#: angle of their mean (degrees): a cell on a face or a gently curved patch, not on an edge.
FACE_NORMAL_SPREAD = 30.0


def face_normals(x: np.ndarray, points: np.ndarray, normals: np.ndarray,
                 owner: np.ndarray) -> np.ndarray:
    """(K, 3) outward unit normal of the surface patch each cell owns, zero where it has none.

    The contact normal between two bodies' ellipsoids tilts wherever the centres are offset
    along the surface (up to 16° between neighbouring flattened surface cells); the solver
    leans contact normals towards these mesh normals instead (``opd_core.solver.contacts``).
    A cell gets one when it owns surface points whose face normals (each turned away from the
    centre) all lie within :data:`FACE_NORMAL_SPREAD` of their mean; edge and corner cells, and
    the interior, get zero.
    """
    k = x.shape[0]
    n = _outward(x, points, normals, owner)
    total = np.zeros((k, 3))
    np.add.at(total, owner, n)
    length = np.linalg.norm(total, axis=1)
    mean = np.divide(total, length[:, None], out=np.zeros((k, 3)), where=length[:, None] > 0.0)
    worst = np.ones(k)
    np.minimum.at(worst, owner, np.einsum("pi,pi->p", n, mean[owner]))
    coherent = (length > 0.0) & (worst >= np.cos(np.radians(FACE_NORMAL_SPREAD)))
    return np.where(coherent[:, None], mean, 0.0)


def matrices_to_quaternions(rot: np.ndarray) -> np.ndarray:
    """(K, 3, 3) rotations → (K, 4) unit quaternions (w, x, y, z) with w >= 0 (Shepperd 1978)."""
    m = rot
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    diag = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    case = np.argmax(diag, axis=1)
    q = np.empty((m.shape[0], 4))
    c = case == 0
    s = 2.0 * np.sqrt(np.maximum(1.0 + tr[c], 1e-300))
    q[c] = np.stack([0.25 * s, (m[c, 2, 1] - m[c, 1, 2]) / s, (m[c, 0, 2] - m[c, 2, 0]) / s,
                     (m[c, 1, 0] - m[c, 0, 1]) / s], axis=1)
    c = case == 1
    s = 2.0 * np.sqrt(np.maximum(1.0 + m[c, 0, 0] - m[c, 1, 1] - m[c, 2, 2], 1e-300))
    q[c] = np.stack([(m[c, 2, 1] - m[c, 1, 2]) / s, 0.25 * s, (m[c, 0, 1] + m[c, 1, 0]) / s,
                     (m[c, 0, 2] + m[c, 2, 0]) / s], axis=1)
    c = case == 2
    s = 2.0 * np.sqrt(np.maximum(1.0 + m[c, 1, 1] - m[c, 0, 0] - m[c, 2, 2], 1e-300))
    q[c] = np.stack([(m[c, 0, 2] - m[c, 2, 0]) / s, (m[c, 0, 1] + m[c, 1, 0]) / s, 0.25 * s,
                     (m[c, 1, 2] + m[c, 2, 1]) / s], axis=1)
    c = case == 3
    s = 2.0 * np.sqrt(np.maximum(1.0 + m[c, 2, 2] - m[c, 0, 0] - m[c, 1, 1], 1e-300))
    q[c] = np.stack([(m[c, 1, 0] - m[c, 0, 1]) / s, (m[c, 0, 2] + m[c, 2, 0]) / s,
                     (m[c, 1, 2] + m[c, 2, 1]) / s, 0.25 * s], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1.0
    return q


def ellipsoid_volumes(radii: np.ndarray) -> np.ndarray:
    """(K,) volumes 4/3 π a b c of (K, 3) semi-axes."""
    return (4.0 / 3.0) * np.pi * radii[:, 0] * radii[:, 1] * radii[:, 2]
