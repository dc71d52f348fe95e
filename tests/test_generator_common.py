"""Shared checks for the generator tests (imported by the other test_generator_* modules).

``check_graph`` asserts every property the issue asks of a generated graph, so each mesh test
states its own expectations and calls it for the rest.
"""

from __future__ import annotations

import warnings

import numpy as np

from opd_core.generator import GeneratorSettings, generate_graph
from opd_core.generator.winding import WindingField
from opd_core.graph import ParticleGraph


def box(size=(1.0, 1.0, 1.0), centre=(0.0, 0.0, 0.0)):
    """Closed, outward-oriented box: (8, 3) vertices, (12, 3) faces."""
    s = np.asarray(size, float) / 2
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * s + centre
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    f = []
    for a, b, c, d in quads:
        f += [[a, b, c], [a, c, d]]
    return v, np.array(f, np.int64)


def icosphere(subdivisions=3, radius=1.0):
    """Closed, outward unit-ish sphere built by subdividing an icosahedron."""
    t = (1 + 5**0.5) / 2
    v = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t],
         [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
         [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
         [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    v = [np.array(p, float) / np.linalg.norm(p) for p in v]
    for _ in range(subdivisions):
        cache: dict = {}

        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in cache:
                p = v[a] + v[b]
                v.append(p / np.linalg.norm(p))
                cache[key] = len(v) - 1
            return cache[key]

        f = [g for a, b, c in f for g in ([a, mid(a, b), mid(c, a)], [b, mid(b, c), mid(a, b)],
                                          [c, mid(c, a), mid(b, c)], [mid(a, b), mid(b, c), mid(c, a)])]
    return np.array(v) * radius, np.array(f, np.int64)


def torus(major=1.0, minor=0.3, n_major=48, n_minor=24):
    """Closed, outward torus around z."""
    u = 2 * np.pi * np.arange(n_major) / n_major
    w = 2 * np.pi * np.arange(n_minor) / n_minor
    uu, ww = np.meshgrid(u, w, indexing="ij")
    r = major + minor * np.cos(ww)
    v = np.stack([r * np.cos(uu), r * np.sin(uu), minor * np.sin(ww)], -1).reshape(-1, 3)
    f = []
    for i in range(n_major):
        for j in range(n_minor):
            a = i * n_minor + j
            b = ((i + 1) % n_major) * n_minor + j
            c = ((i + 1) % n_major) * n_minor + (j + 1) % n_minor
            d = i * n_minor + (j + 1) % n_minor
            f += [[a, b, c], [a, c, d]]
    return v, np.array(f, np.int64)


def grid_sheet(n=12, size=1.0):
    """Open square sheet in the plane z = 0 (no volume)."""
    xs = np.linspace(0, size, n + 1)
    xx, yy = np.meshgrid(xs, xs, indexing="ij")
    v = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], 1)
    f = []
    for i in range(n):
        for j in range(n):
            a = i * (n + 1) + j
            f += [[a, a + n + 1, a + n + 2], [a, a + n + 2, a + 1]]
    return v, np.array(f, np.int64)


def merge(*meshes):
    vs, fs, off = [], [], 0
    for v, f in meshes:
        vs.append(v)
        fs.append(f + off)
        off += v.shape[0]
    return np.concatenate(vs), np.concatenate(fs)


def generate(v, f, **kw) -> ParticleGraph:
    """generate_graph with warnings recorded in meta only (tests check meta['warnings'])."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return generate_graph(v, f, GeneratorSettings(**kw))


def check_graph(g: ParticleGraph, v: np.ndarray, f: np.ndarray, field: WindingField | None = None) -> None:
    """Every invariant the issue asks of a generated graph."""
    g.validate(AssertionError)  # shapes, finiteness, unit q, sorted symmetric CSR, no self edges
    res = g.meta["resolved"]
    deg = g.degrees()
    assert deg.max() <= res["max_num_neighbors"]
    e = g.edges()
    if e.size:
        length = np.linalg.norm(g.x[e[:, 0]] - g.x[e[:, 1]], axis=1)
        assert length.max() <= res["max_distance_neighbors"] * (1 + 1e-12)
    # right-handed frames: det(rot(q)) = +1
    assert np.allclose(np.linalg.det(g.rotation_matrices()), 1.0, atol=1e-9)
    assert np.all(g.radii <= res["max_radius"] * (1 + 1e-12))
    vol = 4.0 / 3.0 * np.pi * g.radii.prod(axis=1)
    assert np.allclose(g.m, res["density"] * vol, rtol=1e-12)
    # one body per connected component, numbered 0..B-1
    assert g.meta["stats"]["components"] == g.body_count == np.unique(g.body).size
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    adj = csr_matrix((np.ones(g.nbr_idx.size), g.nbr_idx, g.nbr_ptr), shape=(g.particle_count,) * 2)
    assert connected_components(adj, directed=False)[0] == g.body_count
    # no edge crosses empty space: its midpoint is inside the solid (or on a sheet particle's edge)
    if e.size and not g.meta["stats"]["sheet_particles"]:
        field = field or WindingField(v, f)
        mids = 0.5 * (g.x[e[:, 0]] + g.x[e[:, 1]])
        out = ~field.inside(mids)
        assert out.mean() < 0.01
        # the few that are not sit in a slit thinner than a quarter spacing: solid is right there
        gap = 0.25 * g.meta["resolved"]["spacing"]
        dirs = np.array([[s0, s1, s2] for s0 in (-1, 0, 1) for s1 in (-1, 0, 1) for s2 in (-1, 0, 1)], float)
        dirs = dirs[np.any(dirs != 0, axis=1)]
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        around = (mids[out][:, None, :] + gap * dirs[None]).reshape(-1, 3)
        assert field.inside(around).reshape(-1, len(dirs)).any(axis=1).all()
