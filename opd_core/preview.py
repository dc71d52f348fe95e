"""Ellipsoids to look at: a triangle mesh for any viewer, and three points per particle for
Blender's animated preview.

The Blender add-on shows a graph as one instanced sphere per particle (geometry nodes), placed,
turned and stretched by three points per particle (:func:`axis_points`): the centre and the tips
of the first two semi-axes. Positions are all a point cache or a shape key can animate, so three
points per frame are what the preview's motion costs (a UV-sphere mesh would cost 26).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import InputError
from .graph import ParticleGraph
from .quaternion import quat_to_matrix_np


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


def axis_points(x: np.ndarray, q: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Each particle as three points: its centre, then the tips of its first and second semi-axes.

    Parameters
    ----------
    x : (..., N, 3) float
        Centres (any leading axes, e.g. frames), metres.
    q : (..., N, 4) float
        Orientations, unit quaternions (w, x, y, z).
    radii : (N, 3) float
        Semi-axes along the columns of rot(q), metres.

    Returns
    -------
    (..., 3N, 3) float64
        The N centres, then the N first-axis tips ``x + a·rot(q)[:, 0]``, then the N second-axis
        tips ``x + b·rot(q)[:, 1]``. The third axis is their cross product (right-handed), of
        length ``radii[:, 2]``: see :func:`axis_point_links`.
    """
    x = np.asarray(x, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    n = radii.shape[0]
    if radii.shape != (n, 3) or x.shape[-2:] != (n, 3) or q.shape[-2:] != (n, 4) or x.shape[:-1] != q.shape[:-1]:
        raise InputError(
            f"axis_points: x {x.shape}, q {q.shape} and radii {radii.shape} do not describe the same "
            f"N particles; give x (..., N, 3), q (..., N, 4) and radii (N, 3)"
        )
    rot = quat_to_matrix_np(q)                                        # (..., N, 3, 3)
    tip_a = x + rot[..., :, 0] * radii[:, 0:1]
    tip_b = x + rot[..., :, 1] * radii[:, 1:2]
    return np.concatenate([x, tip_a, tip_b], axis=-2)


def axis_point_links(radii: np.ndarray) -> dict[str, np.ndarray]:
    """Per point of :func:`axis_points`: what a viewer needs to rebuild each ellipsoid.

    Returns
    -------
    dict of (3N,) arrays
        ``centre`` (bool, True for the first N points), ``tip_a`` and ``tip_b`` (int32: the
        indices of the centre's two tips; tips point at themselves), ``radius_c`` (float32: the
        third semi-axis).
    """
    radii = np.asarray(radii, dtype=np.float64)
    n = radii.shape[0]
    own = np.arange(3 * n, dtype=np.int32)
    tip_a, tip_b = own.copy(), own.copy()
    tip_a[:n] += n
    tip_b[:n] += 2 * n
    centre = np.zeros(3 * n, dtype=bool)
    centre[:n] = True
    return {"centre": centre, "tip_a": tip_a, "tip_b": tip_b,
            "radius_c": np.tile(radii[:, 2], 3).astype(np.float32)}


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
