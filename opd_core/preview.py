"""Ellipsoids as a triangle mesh, to look at a generated graph in Blender or any viewer."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import InputError
from .graph import ParticleGraph


def unit_sphere(segments: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """UV sphere with ``segments`` longitudes and ``segments // 2`` latitudes.

    Returns
    -------
    vertices : (V, 3) float64
        On the unit sphere; poles are single vertices.
    faces : (F, 3) int64
        Outward (counter-clockwise seen from outside).
    """
    if segments < 3:
        raise InputError(f"preview segments = {segments} must be >= 3; give 8 or more")
    rings = max(2, segments // 2)
    theta = np.pi * np.arange(1, rings) / rings
    phi = 2.0 * np.pi * np.arange(segments) / segments
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring = np.stack([st * np.cos(phi), st * np.sin(phi), np.broadcast_to(ct, (rings - 1, segments))], -1)
    v = np.concatenate([[[0.0, 0.0, 1.0]], ring.reshape(-1, 3), [[0.0, 0.0, -1.0]]])
    s = segments
    faces = []
    nxt = (np.arange(s) + 1) % s
    faces.append(np.stack([np.zeros(s, np.int64), 1 + np.arange(s), 1 + nxt], 1))
    for r in range(rings - 2):
        a = 1 + r * s + np.arange(s)
        b = 1 + r * s + nxt
        c = a + s
        d = b + s
        faces.append(np.stack([a, c, d], 1))
        faces.append(np.stack([a, d, b], 1))
    south = v.shape[0] - 1
    last = 1 + (rings - 2) * s
    faces.append(np.stack([np.full(s, south), last + nxt, last + np.arange(s)], 1))
    return v, np.concatenate(faces).astype(np.int64)


def ellipsoid_mesh(graph: ParticleGraph, segments: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """One UV-sphere ellipsoid per particle, in the graph's frame (metres).

    Returns
    -------
    vertices : (N·V, 3) float64
    faces : (N·F, 3) int64
    """
    sv, sf = unit_sphere(segments)
    rot = graph.rotation_matrices()                                  # (N, 3, 3)
    local = sv[None, :, :] * graph.radii[:, None, :]                 # (N, V, 3)
    verts = np.einsum("nij,nvj->nvi", rot, local) + graph.x[:, None, :]
    faces = sf[None, :, :] + (np.arange(graph.particle_count) * sv.shape[0])[:, None, None]
    return verts.reshape(-1, 3), faces.reshape(-1, 3)


def write_ply(path: str | os.PathLike[str], vertices: np.ndarray, faces: np.ndarray) -> Path:
    """Write a binary little-endian PLY (float32 positions, int32 triangles)."""
    path = Path(path)
    v = np.ascontiguousarray(vertices, dtype="<f4")
    f = np.asarray(faces)
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment OPD ellipsoid preview\n"
        f"element vertex {v.shape[0]}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {f.shape[0]}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    rec = np.empty(f.shape[0], dtype=[("n", "u1"), ("i", "<i4", (3,))])
    rec["n"] = 3
    rec["i"] = f
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(v.tobytes())
        fh.write(rec.tobytes())
    return path
