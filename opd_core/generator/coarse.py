"""The coarsest graph: one particle for a whole solid.

A ``max_radius`` larger than the body (a Blender user types a radius in scene units without
knowing the object's size) holds less than one particle of the mesh's volume. The generator
then makes the coarsest graph that fits instead of refusing (see
:func:`.pipeline.generate_graph`), and when one particle fits, it is this one:

- its centre is the solid's centroid and its ellipsoid matches the solid's second moments
  (the cells' rule in :mod:`.ellipsoids`, with the whole solid as one cell), so it turns and
  swings like the body;
- it is then flattened (:func:`.ellipsoids.tangent_to_surface`) until it reaches past no plane
  of the mesh's **convex hull**: a moment-matched ellipsoid reaches 37 % past a box's faces, and
  a body resting on it would hover above the ground. The hull, not the mesh's own faces: every
  concave face in front of the centre (between a bunny's ears) would crush it;
- its thinnest axis is at least :data:`.ellipsoids.MIN_AXIS_RATIO` of its largest, like every
  volume particle's: a plate thinner than that rests on a particle thicker than itself;
- its mass is density × the mesh's volume, not × the ellipsoid's: one ellipsoid that stays within
  the hull holds about half a box's volume, and the body would weigh half as much as the same
  body made of many particles (whose ellipsoids fill the volume).

The per-particle pipeline cannot make this particle: at one particle per body its sampling
grid, its open-sheet test and its per-face flattening all work at the scale of the whole mesh
(measured: a bunny became one flat sheet particle, a duck one ellipsoid covering 3 % of it).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from . import ellipsoids
from .sampling import InteriorSamples

#: A semi-axis bound no solid reaches in the generator's frame (mesh diagonal = 1): the
#: whole-solid ellipsoid is fitted without a clamp, and the requested one applies at the end.
UNCLAMPED = 2.0


def hull_planes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """One point and the outward unit normal of each facet of the convex hull of ``points``.

    Returns
    -------
    (F, 3) facet centroids and (F, 3) normals, or None when the points span no volume.
    """
    try:
        hull = ConvexHull(points)
    except QhullError:
        return None
    return points[hull.simplices].mean(axis=1), hull.equations[:, :3].copy()


def whole_solid_particle(sample: InteriorSamples, hull_points: np.ndarray,
                         max_radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The one ellipsoid that stands for a whole solid (see the module docstring).

    Parameters
    ----------
    sample : InteriorSamples
        Jittered-grid points inside the solid (generator frame: mesh diagonal = 1).
    hull_points : (P, 3) float64
        The mesh's vertices; the ellipsoid stays within their convex hull.
    max_radius : float
        Clamp of every semi-axis, applied after the fit (generator frame).

    Returns
    -------
    x : (1, 3) float64
        Centre.
    radii : (1, 3) float64
        Semi-axes, largest first.
    rot : (1, 3, 3) float64
        Right-handed rotation; column j is the direction of semi-axis j.
    """
    centre = sample.points.mean(axis=0)[None, :]
    label = np.zeros(sample.points.shape[0], np.int64)
    # (the points alone: the s²/12 a grid cell adds along every axis made a 0.1 mm foil's
    # particle 1.2 mm thick, and is below 0.1 % of the moments of a solid the grid resolves)
    cov, _ = ellipsoids.cell_covariances(sample.points, label, centre, 0.0)
    # the thinnest axis is raised to the cells' MIN_AXIS_RATIO only at the end, about the centre:
    # raised before the flattening, a plate's particle sat 2 cm off the 1.4 cm plate, pushed there
    # by the flattening against its two faces in turn. (Not left thinner: a rigid 1 m × 2 cm disc
    # landing tilted by 1e-3 rad at 1 substep per frame was thrown 19 cm up, at 6 % thickness not)
    radii, rot = ellipsoids.fit_ellipsoids(cov, UNCLAMPED, min_ratio=0.0)
    planes = hull_planes(hull_points)
    x = centre
    if planes is not None:
        points, normals = planes
        x, radii, rot = ellipsoids.tangent_to_surface(centre, radii, rot, points, normals,
                                                      np.zeros(points.shape[0], np.int64), UNCLAMPED,
                                                      min_ratio=0.0)
    radii = np.minimum(radii, max_radius)
    return x, np.maximum(radii, ellipsoids.MIN_AXIS_RATIO * radii[:, :1]), rot
