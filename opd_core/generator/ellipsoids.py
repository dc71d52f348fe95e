"""Ellipsoids fitted to each particle's Voronoi cell by matching second moments.

A solid ellipsoid with semi-axes (a, b, c) has covariance R diag(a², b², c²) Rᵀ / 5, the same
second moment the oriented-particles method adds to its moment matrix (Müller & Chentanez 2011,
eq. 9). Each particle's cell (the dense samples nearest to it) is clipped by the surface, so a
cell in a thin part is flat and so is its ellipsoid: radii = √(5 λ) for the eigenvalues λ of
the cell's covariance (times :data:`COVER_SCALE`), orientation = its eigenvectors (a
right-handed frame).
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
