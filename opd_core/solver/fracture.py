"""Fracture: graph edges that break for good, and the graphs without them.

An edge (i, j) of a breakable body has the rest length L̄ = |x̄_i − x̄_j| and the strain
ε = |x_i − x_j| / L̄ − 1 (dimensionless: 0.1 = stretched by 10 %; a compressed edge has ε < 0
and never breaks). It breaks when ε reaches its break strain ε_b, the smaller of its two particles'
(:attr:`~.model.Model.break_strain_s`: the material's ``break_strain`` over the particle's break
weight, so a weight of 0.5 makes a region twice as tough and 0 unbreakable). The shape matching of a soft body's clusters (Müller & Chentanez
2011, §4) holds its edges near their rest length, so ε measures how far a load bends or
stretches the body beyond what its stiffness resists.

A rigid body's edges never stretch under its own fit, so its strain is the one an impact would
impose on it: the velocity change ΔV the contacts gave its mass centre in a substep, over the
speed L/T at which its shape answers (L the body's radius of gyration, T its reference step,
:func:`.settings.reference_step`): ε = |ΔV| T / L. It is carried by the edges that cross the
body's crack plane: the plane through the mass centre that contains the impact's direction and
cuts the body's longest axis across it, so a hard impact splits a rigid body in two (and its
pieces again, on later impacts). Resting on the ground ΔV is g h per substep, far below any
useful ``break_strain``.

When edges broke, :func:`cut_graph` makes each object's graph without them; its bodies are its
connected components (:func:`~opd_core.generator.bodies.graph_components`), and the solver's
model is rebuilt from those graphs (:meth:`.model.Model.without_edges`), so every piece gets its
own whole-body fit (soft or rigid) and collides with the others as a body.
"""

from __future__ import annotations

import numpy as np

from ..graph import ParticleGraph
from ..jit import parallel_kernel, prange


@parallel_kernel
def edges_to_break(x, edge_i, edge_j, rest_length, break_strain, broken):
    """Marks the unbroken edges whose strain reached their break strain; returns nothing.

    x (N, 3) positions (m, solver order); edge_i, edge_j (E,) int64 the edges' particles;
    rest_length (E,) L̄ (m); break_strain (E,) ε_b (> 0); broken (E,) bool, set to True for the
    edges with |x_i − x_j| ≥ (1 + ε_b) L̄ (edges already broken stay broken). Each edge writes
    only its own entry, so the result does not depend on the threads.
    """
    out = broken
    for e in prange(edge_i.shape[0]):
        if out[e]:
            continue
        i, j = edge_i[e], edge_j[e]
        dx = x[i, 0] - x[j, 0]
        dy = x[i, 1] - x[j, 1]
        dz = x[i, 2] - x[j, 2]
        limit = (1.0 + break_strain[e]) * rest_length[e]
        if dx * dx + dy * dy + dz * dz >= limit * limit:
            out[e] = True


def breakable_edges(model) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The edges of ``model`` that can break, each once (i < j, solver order).

    Returns (edge_i, edge_j, rest_length, break_strain), each (E,): the particles, the rest
    length L̄ (m) and the break strain ε_b = the smaller of the two particles' (> 0; an edge with
    an unbreakable particle, ε = 0, is left out).
    """
    ptr, idx = model.nbr_ptr_s, model.nbr_idx_s
    rows = np.repeat(np.arange(model.particle_count, dtype=np.int64), np.diff(ptr))
    a, b = model.break_strain_s[rows], model.break_strain_s[idx]
    eps = np.minimum(a, b)
    keep = (rows < idx) & (a > 0.0) & (b > 0.0)
    i, j = rows[keep], idx[keep]
    rest = np.linalg.norm(model.x_rest_s[i] - model.x_rest_s[j], axis=1)
    return i, j, rest, eps[keep]


def crack_plane_crossing(x_rel: np.ndarray, direction: np.ndarray, edge_i: np.ndarray,
                         edge_j: np.ndarray) -> np.ndarray:
    """Which edges (E,) bool cross a rigid body's crack plane (see the module docstring).

    x_rel (n, 3): the body's particles relative to its mass centre (m); direction (3,): the
    unit direction of the impact; edge_i, edge_j (E,): the edges as rows of ``x_rel``.
    """
    d = direction / max(float(np.linalg.norm(direction)), 1e-300)
    across = x_rel - np.outer(x_rel @ d, d)  # the body seen along the impact
    # its longest axis across the impact: the principal axis of the largest second moment
    moments, axes = np.linalg.eigh(across.T @ across)
    normal = axes[:, int(np.argmax(moments))]
    normal = normal - d * float(normal @ d)
    length = float(np.linalg.norm(normal))
    if length < 1e-12:  # a body without extent across the impact: no crack
        return np.zeros(edge_i.shape[0], dtype=bool)
    side = (x_rel @ (normal / length)) >= 0.0
    return side[edge_i] != side[edge_j]


def cut_graph(graph: ParticleGraph, pairs: np.ndarray) -> ParticleGraph:
    """``graph`` without the edges ``pairs`` (P, 2) (graph-local particle indices, either order);
    bodies relabelled as the connected components of what is left (numbered in order of their
    lowest particle, so the labels do not depend on the order the edges broke in)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    n = graph.particle_count
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    rows = np.repeat(np.arange(n, dtype=np.int64), np.diff(graph.nbr_ptr))
    key = rows * n + graph.nbr_idx
    gone = np.concatenate([pairs[:, 0] * n + pairs[:, 1], pairs[:, 1] * n + pairs[:, 0]])
    keep = ~np.isin(key, gone)
    idx = graph.nbr_idx[keep]
    ptr = np.concatenate([[0], np.cumsum(np.bincount(rows[keep], minlength=n))]).astype(np.int64)
    # the generator's numbering (generator.bodies.graph_components) without importing the
    # generator: components in order of their lowest particle
    adj = csr_matrix((np.ones(idx.shape[0], np.int8), idx, ptr), shape=(n, n))
    _, label = connected_components(adj, directed=False)
    _, first = np.unique(label, return_index=True)
    remap = np.empty(first.size, np.int64)
    remap[np.argsort(first, kind="stable")] = np.arange(first.size)
    body = remap[label]
    meta = dict(graph.meta)
    meta["broken_edges"] = int(meta.get("broken_edges", 0)) + int(pairs.shape[0])
    return ParticleGraph(graph.x, graph.q, graph.radii, graph.m, ptr, idx, body, meta, graph.normal)


def pieces(body: np.ndarray) -> list[np.ndarray]:
    """The particles (graph-local indices) of each body label in ``body`` (n,), in label order."""
    order = np.argsort(body, kind="stable")
    cuts = np.flatnonzero(np.diff(body[order])) + 1
    return np.split(order, cuts)
