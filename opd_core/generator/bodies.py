"""Bodies: connected components of the graph, checked against the solids of the mesh.

A *solid* is a connected region of the inside of the mesh, found independently of the graph by
labelling the occupied cells of the dense sampling grid (26-connected). Overlapping or touching
parts share cells and form one solid; parts apart from each other are separate solids. Each
connected component of the graph becomes a body. A solid whose particles fall into several
components (a split), and a particle with no edge at all, are reported as warnings with a
location, because the solver would let those pieces fall apart.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components


def graph_components(nbr_ptr: np.ndarray, nbr_idx: np.ndarray) -> np.ndarray:
    """(N,) int64 component of each particle, numbered in order of their lowest particle index."""
    n = nbr_ptr.shape[0] - 1
    adj = csr_matrix((np.ones(nbr_idx.shape[0], np.int8), nbr_idx, nbr_ptr), shape=(n, n))
    _, label = connected_components(adj, directed=False)
    _, first = np.unique(label, return_index=True)
    order = np.argsort(first, kind="stable")
    remap = np.empty(order.size, np.int64)
    remap[order] = np.arange(order.size)
    return remap[label]


def grid_solids(cells: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """(M,) int64 solid label (0..S-1) of each occupied grid cell, 26-connected."""
    if cells.shape[0] == 0:
        return np.zeros(0, np.int64)
    mask = np.zeros(tuple(int(s) for s in shape), bool)
    mask[cells[:, 0], cells[:, 1], cells[:, 2]] = True
    lab, _ = ndimage.label(mask, structure=np.ones((3, 3, 3), bool))
    return lab[cells[:, 0], cells[:, 1], cells[:, 2]].astype(np.int64) - 1


def _where(p: np.ndarray) -> str:
    return "(" + ", ".join(f"{c:.4g}" for c in p) + ") m"


def component_warnings(x_world: np.ndarray, body: np.ndarray, degree: np.ndarray,
                       solid: np.ndarray) -> list[str]:
    """Warnings for isolated particles and for solids split into several bodies.

    Parameters
    ----------
    x_world : (N, 3) float64
        Particle centres in metres (for the locations in the messages).
    body : (N,) int64
        Graph component of each particle.
    degree : (N,) int64
    solid : (N,) int64
        Solid of each particle, -1 where unknown (open-sheet particles).
    """
    out: list[str] = []
    isolated = np.flatnonzero(degree == 0) if degree.size > 1 else np.zeros(0, np.int64)
    for i in isolated[:20]:
        out.append(
            f"particle {int(i)} at {_where(x_world[i])} has no neighbour (a part too thin or small "
            f"for the particle size); it moves on its own: raise num_candidate_centers or "
            f"max_distance_neighbors"
        )
    if isolated.size > 20:
        out.append(f"... and {isolated.size - 20} more isolated particles")
    for s in np.unique(solid[(solid >= 0) & (degree > 0)]):
        members = np.flatnonzero((solid == s) & (degree > 0))  # isolated ones are reported above
        comps, sizes = np.unique(body[members], return_counts=True)
        if comps.size < 2:
            continue
        main = comps[np.argmax(sizes)]
        pieces = []
        for c, k in zip(comps, sizes):
            if c == main:
                continue
            centre = x_world[members[body[members] == c]].mean(axis=0)
            pieces.append(f"{int(k)} particle(s) near {_where(centre)}")
        out.append(
            f"one solid split into {comps.size} bodies: besides the main one of {int(sizes.max())} "
            f"particles, {'; '.join(pieces[:5])}{' ...' if len(pieces) > 5 else ''}; they are not "
            f"connected to it (a narrow neck): raise num_candidate_centers or max_distance_neighbors"
        )
    return out
