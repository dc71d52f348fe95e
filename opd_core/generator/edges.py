"""Graph edges: near pairs whose segment stays inside the solid, capped per particle.

An edge (i, j) is made when |x_i − x_j| <= ``max_distance_neighbors``, every probe point on the
open segment between the centres lies in the solid (winding number |w| > 0.5, or within a
tolerance of an open sheet), and both particles still have fewer than ``max_num_neighbors``
edges when the pair's turn comes. Pairs are taken in rounds of each particle's nearest first
(see :func:`cap_degrees`), so the cap is symmetric, deterministic and starves no one. The segment test is what keeps edges from jumping across empty
space between two fingers or two legs: those would bind parts that should move apart.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from ..jit import kernel

#: Probe points on each candidate segment (at t = k / (PROBES + 1)).
PROBES = 5


def candidate_pairs(x: np.ndarray, max_distance: float, max_neighbors: int) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (i < j) among each particle's nearest 2K+2 others within ``max_distance``.

    Returns
    -------
    pairs : (P, 2) int64
    length : (P,) float64
    """
    n = x.shape[0]
    if n < 2:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    k = int(min(n, 2 * max_neighbors + 3))
    dist, idx = cKDTree(x).query(x, k=k, distance_upper_bound=max_distance, workers=-1)
    rows = np.repeat(np.arange(n, dtype=np.int64), k)
    cols = idx.reshape(-1).astype(np.int64)
    ok = (cols < n) & (cols != rows)
    a = np.minimum(rows[ok], cols[ok])
    b = np.maximum(rows[ok], cols[ok])
    key = np.unique(a * n + b)
    pairs = np.stack([key // n, key % n], axis=1)
    length = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
    return pairs, length


def segments_inside(x: np.ndarray, pairs: np.ndarray,
                    in_solid: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """(P,) bool: every probe point of each segment is in the solid.

    Parameters
    ----------
    x : (N, 3) float64
    pairs : (P, 2) int64
    in_solid : callable
        (Q, 3) points → (Q,) bool.
    """
    if pairs.shape[0] == 0:
        return np.zeros(0, bool)
    t = np.arange(1, PROBES + 1) / (PROBES + 1.0)
    a = x[pairs[:, 0]]
    b = x[pairs[:, 1]]
    probes = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]
    ok = in_solid(probes.reshape(-1, 3)).reshape(-1, PROBES)
    return ok.all(axis=1)


@kernel
def _greedy_cap(pairs: np.ndarray, order: np.ndarray, n: int, cap: int) -> np.ndarray:
    """Accept pairs in ``order`` while both ends have fewer than ``cap`` edges."""
    deg = np.zeros(n, np.int64)
    keep = np.zeros(pairs.shape[0], np.bool_)
    for t in range(order.shape[0]):
        e = order[t]
        i = pairs[e, 0]
        j = pairs[e, 1]
        if deg[i] < cap and deg[j] < cap:
            keep[e] = True
            deg[i] += 1
            deg[j] += 1
    return keep


def cap_degrees(pairs: np.ndarray, length: np.ndarray, n: int, cap: int) -> np.ndarray:
    """Subset of ``pairs`` with at most ``cap`` edges per particle.

    Pairs are taken in rounds: round r holds the pairs that are among the r+1 shortest of one
    of their two particles, shortest first within a round (ties by index). Plain shortest-first
    lets the crowded interior fill every neighbour's quota before a particle on the rim gets its
    turn; rounds give every particle its nearest neighbours first.
    """
    if pairs.shape[0] == 0:
        return pairs
    p = pairs.shape[0]
    ends = np.concatenate([pairs[:, 0], pairs[:, 1]])
    lens = np.concatenate([length, length])
    ids = np.concatenate([np.arange(p), np.arange(p)])
    by_end = np.lexsort((ids, lens, ends))
    first = np.searchsorted(ends[by_end], ends[by_end], side="left")
    rank_sorted = np.arange(2 * p) - first
    rank = np.empty(2 * p, np.int64)
    rank[by_end] = rank_sorted
    round_of = np.minimum(rank[:p], rank[p:])
    order = np.lexsort((pairs[:, 1], pairs[:, 0], length, round_of)).astype(np.int64)
    return pairs[_greedy_cap(pairs, order, n, cap)]


def to_csr(pairs: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric CSR lists (sorted rows, self excluded) from undirected (i, j) pairs."""
    rows = np.concatenate([pairs[:, 0], pairs[:, 1]]).astype(np.int64)
    cols = np.concatenate([pairs[:, 1], pairs[:, 0]]).astype(np.int64)
    order = np.lexsort((cols, rows))
    ptr = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(rows, minlength=n), out=ptr[1:])
    return ptr, cols[order]


def build_edges(x: np.ndarray, max_distance: float, max_neighbors: int,
                in_solid: Callable[[np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray, dict]:
    """Edges of the particle graph.

    Returns
    -------
    nbr_ptr : (N+1,) int64
    nbr_idx : (2E,) int64
    stats : dict
        ``candidates``, ``rejected_empty_space`` (segments that left the solid), ``rejected_cap``.
    """
    n = x.shape[0]
    pairs, length = candidate_pairs(x, max_distance, max_neighbors)
    inside = segments_inside(x, pairs, in_solid)
    kept = cap_degrees(pairs[inside], length[inside], n, max_neighbors)
    ptr, idx = to_csr(kept, n)
    stats = {
        "candidates": int(pairs.shape[0]),
        "rejected_empty_space": int((~inside).sum()),
        "rejected_cap": int(inside.sum() - kept.shape[0]),
    }
    return ptr, idx, stats
