"""Particle graphs built in code for the solver tests and benchmarks (no generator needed).

Lattices of spheres (or flattened ellipsoids) with neighbours within ``reach`` × spacing, fixed
seeds for the small random perturbations. Everything is in metres and kilograms.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from opd_core.graph import ParticleGraph


def graph_from_points(points, radius, density=1000.0, reach=1.5, radii=None, q=None, body=None):
    """Graph of particles at ``points`` joined to neighbours within ``reach × spacing``."""
    x = np.asarray(points, dtype=np.float64)
    n = x.shape[0]
    if radii is None:
        radii = np.full((n, 3), float(radius))
    radii = np.asarray(radii, dtype=np.float64)
    if q is None:
        q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    m = density * 4.0 / 3.0 * np.pi * radii.prod(axis=1)
    tree = cKDTree(x)
    pairs = tree.query_pairs(reach * 2.0 * float(radius), output_type="ndarray")
    if body is None:
        body = np.zeros(n, dtype=np.int64)
    body = np.asarray(body, dtype=np.int64)
    if pairs.size:
        pairs = pairs[body[pairs[:, 0]] == body[pairs[:, 1]]]
    rows = np.concatenate([pairs[:, 0], pairs[:, 1]]) if pairs.size else np.zeros(0, np.int64)
    cols = np.concatenate([pairs[:, 1], pairs[:, 0]]) if pairs.size else np.zeros(0, np.int64)
    order = np.lexsort((cols, rows))
    rows, cols = rows[order], cols[order]
    ptr = np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=n))]).astype(np.int64)
    return ParticleGraph(x, q, radii, m, ptr, cols.astype(np.int64), body, {"source": "solver_graphs"})


def lattice_points(nx, ny, nz, spacing, origin=(0.0, 0.0, 0.0)):
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1)
    return g.reshape(-1, 3) * spacing + np.asarray(origin, dtype=np.float64)


def box(nx=3, ny=3, nz=3, spacing=0.1, origin=(0.0, 0.0, 0.0), density=1000.0):
    """A lattice box of spheres touching their neighbours (radius = spacing / 2)."""
    return graph_from_points(lattice_points(nx, ny, nz, spacing, origin), spacing / 2, density)


def ball(radius=0.3, spacing=0.1, centre=(0.0, 0.0, 0.0), density=1000.0):
    """Lattice points inside a sphere."""
    k = int(np.ceil(radius / spacing))
    pts = lattice_points(2 * k + 1, 2 * k + 1, 2 * k + 1, spacing, (-k * spacing,) * 3)
    pts = pts[np.linalg.norm(pts, axis=1) <= radius + 1e-9]
    return graph_from_points(pts + np.asarray(centre), spacing / 2, density)


def cantilever(length=8, width=2, spacing=0.1, origin=(0.0, 0.0, 1.0), density=1000.0):
    """A beam along +x of ``length × width × width`` particles; pin the x = 0 layer."""
    return graph_from_points(lattice_points(length, width, width, spacing, origin), spacing / 2, density)


def chain(count=5, spacing=0.1, origin=(0.0, 0.0, 1.0), flat=False):
    """Particles in a line along x (ellipsoids flattened in z if ``flat``)."""
    pts = np.zeros((count, 3))
    pts[:, 0] = np.arange(count) * spacing
    pts += np.asarray(origin)
    radii = None
    if flat:
        radii = np.tile([spacing / 2, spacing / 2, spacing / 6], (count, 1))
    return graph_from_points(pts, spacing / 2, radii=radii, reach=1.1)


def random_rotations(n, seed):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    return q


def jittered(graph: ParticleGraph, seed=0, amount=0.05, rotate=True, aspect=True):
    """Copy of ``graph`` with jittered centres, random rest orientations and ellipsoid radii."""
    rng = np.random.default_rng(seed)
    n = graph.particle_count
    r0 = float(graph.radii.min())
    x = graph.x + rng.uniform(-amount, amount, size=(n, 3)) * r0
    q = random_rotations(n, seed + 1) if rotate else graph.q
    radii = graph.radii * (rng.uniform(0.6, 1.0, size=(n, 3)) if aspect else 1.0)
    m = 1000.0 * 4.0 / 3.0 * np.pi * radii.prod(axis=1)
    return ParticleGraph(x, q, radii, m, graph.nbr_ptr, graph.nbr_idx, graph.body, dict(graph.meta),
                         graph.normal)


def with_face_normals(graph: ParticleGraph) -> ParticleGraph:
    """Copy of a box-shaped ``graph`` whose particles carry the normal of the box face they
    are nearest to (relative to the box's half-extents; ties to the first axis)."""
    lo, hi = graph.x.min(0), graph.x.max(0)
    rel = (graph.x - 0.5 * (lo + hi)) / np.maximum(0.5 * (hi - lo), 1e-12)
    axis = np.argmax(np.abs(rel), axis=1)
    normal = np.zeros_like(graph.x)
    normal[np.arange(graph.particle_count), axis] = np.where(rel[np.arange(graph.particle_count), axis] < 0, -1.0, 1.0)
    return ParticleGraph(graph.x, graph.q, graph.radii, graph.m, graph.nbr_ptr, graph.nbr_idx,
                         graph.body, dict(graph.meta), normal)


def voxel_bunny(target_particles, path="tests/data/bunny.ply", height=None):
    """Voxel lattice inside the bunny mesh with about ``target_particles`` particles."""
    import trimesh

    mesh = trimesh.load(path, force="mesh")
    v = np.asarray(mesh.vertices, dtype=np.float64)
    if height is not None:
        v = v * (height / (v[:, 2].max() - v[:, 2].min()))
        mesh = trimesh.Trimesh(v, mesh.faces, process=False)
    vol = abs(float(mesh.volume))
    spacing = (vol / target_particles) ** (1.0 / 3.0)
    lo, hi = v.min(0), v.max(0)
    counts = np.ceil((hi - lo) / spacing).astype(int) + 1
    pts = lattice_points(*counts, spacing, lo)
    inside = mesh.contains(pts)
    return graph_from_points(pts[inside], spacing / 2)


def moved(graph, offset=(0.0, 0.0, 0.0), rotation=None):
    """Copy of ``graph`` rotated by the quaternion ``rotation`` about its centroid, then shifted."""
    from opd_core.quaternion import quat_multiply_np, quat_to_matrix_np

    x = graph.x
    q = graph.q
    normal = graph.normal
    if rotation is not None:
        c = x.mean(0)
        x = (x - c) @ quat_to_matrix_np(rotation).T + c
        q = quat_multiply_np(np.broadcast_to(rotation, q.shape), q)
        normal = normal @ quat_to_matrix_np(rotation).T
    return ParticleGraph(x + np.asarray(offset), q, graph.radii, graph.m, graph.nbr_ptr,
                         graph.nbr_idx, graph.body, graph.meta, normal)
