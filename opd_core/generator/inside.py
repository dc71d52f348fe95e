"""A cached inside test: one winding number per grid corner instead of one per query point.

The generator asks "is this point inside?" tens of millions of times at 100k particles (dense
samples, segment probes). A coarse grid answers most of those without a winding number: a cell
that no triangle's bounding box touches and whose eight corners agree is all inside or all
outside (the winding number only jumps across the surface; where it varies smoothly, near a
hole, a flip strictly inside a cell with agreeing corners would be a pocket smaller than the
cell). Points in the other cells — a shell about one cell thick around the surface — get an
exact evaluation from :class:`~.winding.WindingField`.
"""

from __future__ import annotations

import numpy as np

from ..jit import kernel, parallel_kernel, prange
from .winding import WindingField


@kernel
def _mark_triangle_cells(tri, origin, cell, shape):
    """(nx, ny, nz) bool: cells touched by the bounding box of some triangle."""
    marked = np.zeros((shape[0], shape[1], shape[2]), np.bool_)
    lo_i = np.empty(3, np.int64)
    hi_i = np.empty(3, np.int64)
    for f in range(tri.shape[0]):
        for a in range(3):
            lo = min(tri[f, 0, a], tri[f, 1, a], tri[f, 2, a])
            hi = max(tri[f, 0, a], tri[f, 1, a], tri[f, 2, a])
            lo_i[a] = max(0, min(shape[a] - 1, int(np.floor((lo - origin[a]) / cell))))
            hi_i[a] = max(0, min(shape[a] - 1, int(np.floor((hi - origin[a]) / cell))))
        for i in range(lo_i[0], hi_i[0] + 1):
            for j in range(lo_i[1], hi_i[1] + 1):
                for k in range(lo_i[2], hi_i[2] + 1):
                    marked[i, j, k] = True
    return marked


@kernel
def _clean_cells(marked, corner_in):
    """(nx, ny, nz) int8: 1 = all inside, 0 = all outside, -1 = needs exact evaluation."""
    nx, ny, nz = marked.shape
    state = np.empty((nx, ny, nz), np.int8)
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                if marked[i, j, k]:
                    state[i, j, k] = -1
                    continue
                first = corner_in[i, j, k]
                same = True
                for di in range(2):
                    for dj in range(2):
                        for dk in range(2):
                            if corner_in[i + di, j + dj, k + dk] != first:
                                same = False
                state[i, j, k] = (1 if first else 0) if same else -1
    return state


@parallel_kernel
def _lookup(points, origin, cell, state):
    """(P,) int8 per point: 1 inside, 0 outside (also off the grid), -1 unknown."""
    n = points.shape[0]
    out = np.empty(n, np.int8)
    nx, ny, nz = state.shape
    for p in prange(n):
        i = int(np.floor((points[p, 0] - origin[0]) / cell))
        j = int(np.floor((points[p, 1] - origin[1]) / cell))
        k = int(np.floor((points[p, 2] - origin[2]) / cell))
        if i < 0 or j < 0 or k < 0 or i >= nx or j >= ny or k >= nz:
            out[p] = 0
        else:
            out[p] = state[i, j, k]
    return out


class InsideGrid:
    """Inside test accelerated by a grid of cell size ``cell`` over the box [lo, hi].

    Parameters
    ----------
    field : WindingField
    lo, hi : (3,) float64
        Box that holds every triangle.
    cell : float
        Grid cell edge (the generator uses the particle spacing).
    """

    def __init__(self, field: WindingField, lo: np.ndarray, hi: np.ndarray, cell: float) -> None:
        self.field = field
        self.cell = float(cell)
        # at most ~4M cells: past that the grid costs more than it saves
        self.cell = max(self.cell, float(np.prod(hi - lo + 2 * cell) / 4e6) ** (1 / 3))
        self.origin = np.asarray(lo, np.float64) - self.cell
        shape = np.ceil((np.asarray(hi) - self.origin) / self.cell).astype(np.int64) + 1
        self.shape = shape
        idx = np.stack(np.meshgrid(*(np.arange(s + 1) for s in shape), indexing="ij"), -1).reshape(-1, 3)
        corner_in = field.inside(self.origin + idx * self.cell).reshape(tuple(shape + 1))
        marked = _mark_triangle_cells(field.tri, self.origin, self.cell, shape)
        self.state = _clean_cells(marked, corner_in)
        self.exact_evaluations = 0

    def inside(self, points: np.ndarray) -> np.ndarray:
        """(P,) bool, the same answer as ``field.inside`` (see the module docstring)."""
        pts = np.ascontiguousarray(np.asarray(points, np.float64).reshape(-1, 3))
        s = _lookup(pts, self.origin, self.cell, self.state)
        out = s == 1
        unknown = np.flatnonzero(s < 0)
        if unknown.size:
            self.exact_evaluations += unknown.size
            out[unknown] = self.field.inside(pts[unknown])
        return out
