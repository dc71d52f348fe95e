"""Sampling the solid: jittered-grid interior points, surface points, and Lloyd relaxation.

Particle centres come from a centroidal Voronoi tessellation (CVT) of dense interior samples:
random seeded initial centres, then Lloyd iterations (each dense sample to its nearest centre,
each centre to the mean of its samples). The cells that result are the particles' territories;
their second moments give the ellipsoids (:mod:`.ellipsoids`). Everything is seeded through one
``numpy.random.Generator``, and scipy's k-d tree answers each query independently, so results
are bit-identical from run to run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from .winding import WindingField

#: Dense interior samples per particle (a 3 × 3 × 3 block of jittered grid cells).
SAMPLES_PER_PARTICLE = 27
#: Dense surface samples per sheet particle.
SURFACE_SAMPLES_PER_PARTICLE = 24
#: Lloyd iterations of the CVT.
LLOYD_ITERATIONS = 8
#: Samples per centre used by the Lloyd iterations (all samples are used for the final cells).
LLOYD_SAMPLES_PER_CENTRE = 12
#: Points evaluated per winding-number batch (bounds memory).
BATCH = 1 << 20


@dataclass
class InteriorSamples:
    """Jittered-grid points inside the solid.

    Attributes
    ----------
    points : (M, 3) float64
        Sample positions (normalised frame).
    cells : (M, 3) int64
        Grid cell index of each sample.
    shape : (3,) int64
        Grid size in cells.
    spacing : float
        Grid cell edge s; each sample stands for s³ of volume.
    """

    points: np.ndarray
    cells: np.ndarray
    shape: np.ndarray
    spacing: float

    @property
    def volume(self) -> float:
        return float(self.points.shape[0] * self.spacing**3)


def jittered_interior(inside: Callable[[np.ndarray], np.ndarray], lo: np.ndarray, hi: np.ndarray,
                      spacing: float, rng: np.random.Generator) -> InteriorSamples:
    """One jittered point per grid cell of edge ``spacing`` over the box [lo, hi], kept if inside.

    Parameters
    ----------
    inside : callable
        (P, 3) points → (P,) bool inside test.
    lo, hi : (3,) float64
        Box corners.
    spacing : float
        Cell edge.
    rng : numpy.random.Generator
        Consumed in a fixed order (x-major slabs).
    """
    shape = np.maximum(np.ceil((hi - lo) / spacing).astype(np.int64), 1)
    origin = 0.5 * (lo + hi) - 0.5 * shape * spacing
    plane = int(shape[1] * shape[2])
    slab = max(1, BATCH // plane)
    pts_out, cells_out = [], []
    jk = np.stack(np.meshgrid(np.arange(shape[1]), np.arange(shape[2]), indexing="ij"), -1).reshape(-1, 2)
    for i0 in range(0, int(shape[0]), slab):
        i1 = min(int(shape[0]), i0 + slab)
        ii = np.repeat(np.arange(i0, i1), plane)
        cells = np.column_stack([ii, np.tile(jk, (i1 - i0, 1))]).astype(np.int64)
        pts = origin + (cells + rng.random(cells.shape)) * spacing
        keep = inside(pts)
        pts_out.append(pts[keep])
        cells_out.append(cells[keep])
    return InteriorSamples(np.concatenate(pts_out), np.concatenate(cells_out), shape, float(spacing))


def estimate_volume(field: WindingField, lo: np.ndarray, hi: np.ndarray,
                    rng: np.random.Generator, min_inside: int = 2000) -> float:
    """Volume inside the surface from jittered grids, refined until ``min_inside`` points hit.

    Returns 0.0 when even the finest grid (about 2M cells) finds fewer than 8 inside points:
    the mesh then has no usable volume (an open sheet, or a solid far thinner than its box).
    """
    sample = volume_sample(field, lo, hi, rng, min_inside)
    return sample.volume if sample is not None else 0.0


def volume_sample(field: WindingField, lo: np.ndarray, hi: np.ndarray,
                  rng: np.random.Generator, min_inside: int = 2000) -> InteriorSamples | None:
    """The jittered grid :func:`estimate_volume` measures the volume with (its inside points),
    or None when it finds no usable volume. The generator's coarsest graph (one particle for
    the whole solid, :mod:`.coarse`) takes its moments from these points."""
    # a flat box (an open plane) still gets a grid of bounded size
    ext = np.maximum(hi - lo, 0.01 * np.max(hi - lo))
    cells = 32768
    while True:
        s = float(np.prod(ext) / cells) ** (1.0 / 3.0)
        sample = jittered_interior(field.inside, lo, hi, s, rng)
        n_in = sample.points.shape[0]
        # nothing inside at 262k cells: an open sheet (or a part far thinner than its box)
        if n_in >= min_inside or cells >= 1 << 21 or (n_in == 0 and cells >= 1 << 18):
            return sample if n_in >= 8 else None
        cells *= 8


def surface_samples(vertices: np.ndarray, faces: np.ndarray, count: int,
                    rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``count`` area-uniform points on the triangles, and the face each lies on.

    Returns
    -------
    points : (count, 3) float64
    face : (count,) int64
    """
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    cdf = np.cumsum(area)
    face = np.searchsorted(cdf, rng.random(count) * cdf[-1], side="right")
    face = np.minimum(face, faces.shape[0] - 1)
    u = rng.random((count, 2))
    flip = u.sum(axis=1) > 1.0
    u[flip] = 1.0 - u[flip]
    t = tri[face]
    pts = t[:, 0] + u[:, :1] * (t[:, 1] - t[:, 0]) + u[:, 1:] * (t[:, 2] - t[:, 0])
    return pts, face


def morton_order(x: np.ndarray, bits: int = 16) -> np.ndarray:
    """(M,) stable order of the (M, 3) points along a Z-order (Morton) curve."""
    span = max(float(np.ptp(x, axis=0).max()), 1e-300)
    top = (1 << bits) - 1
    q = np.clip((x - x.min(axis=0)) / span * top, 0, top).astype(np.int64)
    code = np.zeros(x.shape[0], np.int64)
    for bit in range(bits):
        for a in range(3):
            code |= ((q[:, a] >> bit) & 1) << (3 * bit + a)
    return np.argsort(code, kind="stable")


def lloyd_cvt(samples: np.ndarray, count: int, rng: np.random.Generator,
              iterations: int = LLOYD_ITERATIONS) -> tuple[np.ndarray, np.ndarray]:
    """Centroidal Voronoi tessellation of a point set by Lloyd's algorithm (k-means).

    Parameters
    ----------
    samples : (M, 3) float64
    count : int
        Wanted centres, at most M.
    rng : numpy.random.Generator
        Sets the phase of the initial centres along the curve (and the iterations' subset).

    Returns
    -------
    centres : (K, 3) float64
        Cell centroids, K <= count (cells that lose all their samples are dropped).
    label : (M,) int64
        Cell of each sample, 0..K-1.
    """
    m = samples.shape[0]
    count = int(min(count, m))
    # start from samples evenly spaced along a Z-order curve (a random phase from the seed):
    # every region gets its share from the start, which random picks do not give a long bar
    curve = morton_order(samples)
    step = m / count
    init = curve[(rng.random() * step + step * np.arange(count)).astype(np.int64).clip(0, m - 1)]
    centres = samples[np.sort(init)].copy()
    # the iterations only need a few samples per centre; a seeded subset keeps them cheap
    sub_count = min(m, LLOYD_SAMPLES_PER_CENTRE * count)
    sub = samples if sub_count == m else samples[np.sort(rng.choice(m, size=sub_count, replace=False))]
    for _ in range(iterations):
        _, label = cKDTree(centres).query(sub, workers=-1)
        n = np.bincount(label, minlength=centres.shape[0]).astype(np.float64)
        live = n > 0
        for a in range(3):
            s = np.bincount(label, weights=sub[:, a], minlength=centres.shape[0])
            centres[live, a] = s[live] / n[live]
    _, label = cKDTree(centres).query(samples, workers=-1)
    label = label.astype(np.int64)
    # drop empty cells and renumber
    n = np.bincount(label, minlength=centres.shape[0])
    live = np.flatnonzero(n > 0)
    remap = np.full(centres.shape[0], -1, np.int64)
    remap[live] = np.arange(live.size)
    label = remap[label]
    centres = np.column_stack([
        np.bincount(label, weights=samples[:, a], minlength=live.size) for a in range(3)
    ]) / n[live][:, None]
    return centres, label
