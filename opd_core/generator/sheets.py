"""Open sheets: faces with no volume behind them get one layer of flat ellipsoids.

A face bounds a volume when a point a short way off it on one side is clearly inside
(|w| > :data:`VOLUME_SIDE_THRESHOLD`). On a closed surface one side reads w ≈ 1 and the other
≈ 0; beside an open sheet (a plane, a cloth) both sides read |w| ≈ 0.5, and beside a part
thinner than the probe offset both sides are outside. Those faces are *sheet faces*: they are
sampled on the surface, relaxed into one layer of cells by Lloyd's algorithm (two sides of a
very thin part merge into their mid-surface), and each cell gets a flat ellipsoid. The method
handles such 2-D structures (Müller & Chentanez 2011, section 5).
"""

from __future__ import annotations

import numpy as np

from .winding import WindingField

#: |w| on the inner side of a face that bounds a volume.
VOLUME_SIDE_THRESHOLD = 0.75
#: Probe offset from a face, in particle spacings.
PROBE_OFFSET = 0.25


def face_areas_normals(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F,) areas and (F, 3) unit normals (zero for degenerate faces)."""
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    a2 = np.linalg.norm(n, axis=1)
    unit = np.where(a2[:, None] > 0, n / np.where(a2 > 0, a2, 1.0)[:, None], 0.0)
    return 0.5 * a2, unit


def classify_sheet_faces(field: WindingField, vertices: np.ndarray, faces: np.ndarray,
                         spacing: float) -> np.ndarray:
    """(F,) bool: faces with no volume on either side at distance PROBE_OFFSET × spacing.

    Faces are binned into cubes of edge PROBE_OFFSET × spacing by centroid and the largest
    face of each bin speaks for the bin (in order of area, then index): the answer is only
    needed at the particle resolution, and a dense scan would cost two winding numbers per
    face.
    """
    area, normal = face_areas_normals(vertices, faces)
    centroid = vertices[faces].mean(axis=1)
    eps = PROBE_OFFSET * spacing
    key = np.floor(centroid / eps).astype(np.int64)
    _, inverse = np.unique(key, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.lexsort((np.arange(area.size), -area, inverse))
    first = np.ones(order.size, bool)
    first[1:] = inverse[order][1:] != inverse[order][:-1]
    rep = order[first]  # one face per bin, bins in increasing order
    w_plus = np.abs(field(centroid[rep] + eps * normal[rep]))
    w_minus = np.abs(field(centroid[rep] - eps * normal[rep]))
    return (np.maximum(w_plus, w_minus) <= VOLUME_SIDE_THRESHOLD)[inverse]


#: A sheet sample with more dense interior samples within the sheet tolerance than this
#: fraction of a full ball's worth lies against a thick volume (a half ball holds 0.5; a part
#: thinner than the probe offset about 0.37), and the volume represents it.
ATTACHED_FRACTION = 0.45


def free_sheet_samples(crowd: np.ndarray, radius: float, dense_spacing: float) -> np.ndarray:
    """(S,) bool: sheet samples that do not lie against a thick volume.

    Parameters
    ----------
    crowd : (S,) int
        Dense interior samples within ``radius`` of each sheet sample.
    radius : float
        The sheet tolerance.
    dense_spacing : float
        Edge of the dense grid's cells (one sample each).

    Sheet faces beside a thick volume (the rim of a hole, a lid's seam) are slivers of the
    classification; the volume already fills them.
    """
    full_ball = (4.0 / 3.0) * np.pi * radius**3 / dense_spacing**3
    return crowd < ATTACHED_FRACTION * full_ball
