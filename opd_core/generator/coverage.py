"""How well the ellipsoids fill the solid: the two numbers the summary reports.

- ``coverage``: the fraction of the solid (interior points, plus surface points of open
  sheets) that lies inside at least one ellipsoid. 1.0 = no gaps.
- ``coverage_interior``: the same for the points at least half a spacing inside the closed
  surface (if no point of the solid is that deep, a plate, the points deeper than half the
  deepest one). The surface cells' ellipsoids are flattened onto the surface
  (:func:`.ellipsoids.tangent_to_surface`): they touch each face but leave shallow dimples
  between their tangent points, within about a quarter spacing of it, so ``coverage`` is
  lower than ``coverage_interior``.
- ``outside``: the fraction of the volume of the volume particles' ellipsoids (counted with
  overlap) that lies outside the mesh. 0.0 = nothing sticks out.

Both are Monte Carlo estimates with a fixed seed and :data:`PROBES` points, so their standard
error is below 0.5 percentage points.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

#: Monte Carlo points per estimate.
PROBES = 10000
#: Nearest ellipsoids tested per point.
NEAREST = 16


def inside_any_ellipsoid(points: np.ndarray, x: np.ndarray, rot: np.ndarray,
                         radii: np.ndarray) -> np.ndarray:
    """(P,) bool: each point is inside one of its NEAREST closest-centred ellipsoids.

    Parameters
    ----------
    points : (P, 3) float64
    x : (N, 3) float64
        Centres.
    rot : (N, 3, 3) float64
        Columns = semi-axis directions.
    radii : (N, 3) float64
    """
    k = int(min(NEAREST, x.shape[0]))
    _, idx = cKDTree(x).query(points, k=k, workers=-1)
    idx = idx.reshape(points.shape[0], k)
    d = points[:, None, :] - x[idx]                      # (P, k, 3)
    local = np.einsum("pkji,pkj->pki", rot[idx], d)      # Rᵀ d
    r2 = np.sum((local / radii[idx]) ** 2, axis=2)
    return np.any(r2 <= 1.0, axis=1)


def coverage_stats(solid_points: np.ndarray, x: np.ndarray, rot: np.ndarray, radii: np.ndarray,
                   volume_particles: np.ndarray, inside: Callable[[np.ndarray], np.ndarray],
                   seed: int, surface: np.ndarray | None = None,
                   depth: float = 0.0) -> dict[str, float]:
    """``coverage``, ``coverage_interior`` and ``outside`` (see module docstring), in the
    generator's frame.

    Parameters
    ----------
    solid_points : (M, 3) float64
        Points of the solid (dense interior samples and sheet samples).
    volume_particles : (N,) bool
        Which particles count for ``outside``.
    inside : callable
        (Q, 3) → (Q,) bool, the mesh's inside test.
    seed : int
    surface : (S, 3) float64, optional
        Points on the closed surface; without them ``coverage_interior`` = ``coverage``.
    depth : float
        How far inside ``coverage_interior`` starts (half a spacing).
    """
    rng = np.random.default_rng([seed, 7])
    out = {"coverage": float("nan"), "coverage_interior": float("nan"), "outside": 0.0}
    if solid_points.shape[0]:
        pick = rng.choice(solid_points.shape[0], size=min(PROBES, solid_points.shape[0]), replace=False)
        probes = solid_points[np.sort(pick)]
        covered = inside_any_ellipsoid(probes, x, rot, radii)
        out["coverage"] = float(covered.mean())
        deep = np.ones(probes.shape[0], bool)
        if surface is not None and surface.shape[0]:
            dist = cKDTree(surface).query(probes, workers=-1)[0]
            # a solid thinner than a spacing (a plate): its inner half
            deep = dist >= min(depth, 0.5 * float(dist.max()))
        out["coverage_interior"] = float(covered[deep].mean())  # (the deepest probe is always in)
    vp = np.flatnonzero(volume_particles)
    if vp.size:
        vol = radii[vp].prod(axis=1)
        which = vp[np.searchsorted(np.cumsum(vol), rng.random(PROBES) * vol.sum(), side="right").clip(0, vp.size - 1)]
        u = rng.normal(size=(PROBES, 3))
        u *= (rng.random(PROBES) ** (1.0 / 3.0) / np.linalg.norm(u, axis=1))[:, None]
        pts = x[which] + np.einsum("pij,pj->pi", rot[which], u * radii[which])
        out["outside"] = float(1.0 - inside(pts).mean())
    return out
