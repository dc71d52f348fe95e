"""Skinning: weights relative to particle size, identity at rest, rigid motion, DQS vs LBS."""

from __future__ import annotations

import numpy as np
import pytest

from opd_core.errors import InputError
from opd_core.graph import ParticleGraph
from opd_core.quaternion import axis_angle_to_quat_np, quat_multiply_np, quat_to_matrix_np
from opd_core.skinning import SkinningSettings, SkinningWeights, skin, skin_dqs, skin_lbs


# --------------------------------------------------------------------------- fixtures
def lattice_graph(shape=(4, 3, 3), spacing=0.1, seed=0, offset=(0.0, 0.0, 0.0), body=0) -> ParticleGraph:
    """Particles on a jittered lattice, edges between lattice neighbours (6-connectivity)."""
    rng = np.random.default_rng(seed)
    idx = np.array(list(np.ndindex(*shape)))
    x = idx * spacing + rng.uniform(-0.1, 0.1, size=idx.shape) * spacing + np.asarray(offset)
    q = rng.normal(size=(len(x), 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    radii = spacing * rng.uniform(0.4, 0.7, size=(len(x), 3))
    lookup = {tuple(p): i for i, p in enumerate(idx)}
    nbrs = [[] for _ in range(len(x))]
    for i, p in enumerate(idx):
        for d in np.vstack([np.eye(3, dtype=int), -np.eye(3, dtype=int)]):
            j = lookup.get(tuple(p + d))
            if j is not None:
                nbrs[i].append(j)
    ptr = np.cumsum([0] + [len(n) for n in nbrs])
    nidx = np.concatenate([sorted(n) for n in nbrs])
    return ParticleGraph(x, q, radii, np.ones(len(x)), ptr, nidx, np.full(len(x), body))


def vertices_around(graph: ParticleGraph, count=400, seed=1, spread=1.5) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo, hi = graph.x.min(axis=0), graph.x.max(axis=0)
    centre, half = (lo + hi) / 2, (hi - lo) / 2 * spread + 1e-3
    return centre + rng.uniform(-1, 1, size=(count, 3)) * half


def random_rotation(seed):
    rng = np.random.default_rng(seed)
    return axis_angle_to_quat_np(rng.normal(size=3), rng.uniform(0.3, 3.0))


def naive_skin(weights: SkinningWeights, x, q, method):
    """Slow obvious reference: per vertex, per influence."""
    out = np.empty((weights.vertex_count, 3))
    rel = quat_multiply_np(q, weights.rest_q * np.array([1, -1, -1, -1]))
    rel /= np.linalg.norm(rel, axis=1, keepdims=True)
    rel[rel[:, 0] < 0] *= -1
    rot = quat_to_matrix_np(rel)
    trans = x - np.einsum("nij,nj->ni", rot, weights.rest_x)
    for v, p in enumerate(weights.rest_vertices):
        if method == "lbs":
            out[v] = sum(w * (rot[j] @ p + trans[j]) for j, w in zip(weights.indices[v], weights.weights[v]))
            continue
        real = np.zeros(4)
        dual = np.zeros(4)
        ref = rel[weights.indices[v, 0]]
        for j, w in zip(weights.indices[v], weights.weights[v]):
            r = rel[j]
            d = 0.5 * quat_multiply_np(np.concatenate([[0.0], trans[j]]), r)
            s = -1.0 if np.dot(r, ref) < 0 else 1.0
            real += s * w * r
            dual += s * w * d
        n = np.linalg.norm(real)
        real, dual = real / n, dual / n
        t = 2.0 * quat_multiply_np(dual, real * np.array([1, -1, -1, -1]))[1:]
        out[v] = quat_to_matrix_np(real) @ p + t
    return out


@pytest.fixture(scope="module")
def graph():
    return lattice_graph()


@pytest.fixture(scope="module")
def weights(graph):
    return SkinningWeights.from_graph(vertices_around(graph), graph)


# --------------------------------------------------------------------------- weights
def test_weights_are_normalised_and_cover_every_vertex(weights):
    assert weights.indices.shape == weights.weights.shape == (400, 4)
    np.testing.assert_allclose(weights.weights.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    assert np.all(weights.weights[:, 0] > 0)
    assert np.all(np.diff(weights.weights, axis=1) <= 0)  # heaviest first


def test_far_and_loose_vertices_get_an_influence(graph):
    far = np.array([[100.0, 0.0, 0.0], [-1e4, 3e3, 2e2], [0.15, 0.1, 5.0]])
    w = SkinningWeights.from_graph(far, graph)
    np.testing.assert_allclose(w.weights.sum(axis=1), 1.0)
    assert np.all(np.isfinite(w.weights))
    moved = graph.x + np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(skin_lbs(w, moved, graph.q), far + [0, 0, 1], atol=1e-9)


def test_weights_are_scale_invariant(graph):
    verts = vertices_around(graph)
    base = SkinningWeights.from_graph(verts, graph)
    s = 1234.5
    big = ParticleGraph(graph.x * s, graph.q, graph.radii * s, graph.m, graph.nbr_ptr, graph.nbr_idx, graph.body)
    scaled = SkinningWeights.from_graph(verts * s, big)
    np.testing.assert_array_equal(scaled.indices, base.indices)
    np.testing.assert_allclose(scaled.weights, base.weights, atol=1e-9)


def test_influences_stay_in_the_nearest_body():
    a = lattice_graph((3, 3, 3), seed=2)
    b = lattice_graph((3, 3, 3), seed=3, offset=(0.32, 0.0, 0.0))  # touching a
    n = a.particle_count
    both = ParticleGraph(
        np.vstack([a.x, b.x]), np.vstack([a.q, b.q]), np.vstack([a.radii, b.radii]),
        np.ones(2 * n), np.concatenate([a.nbr_ptr, b.nbr_ptr[1:] + a.nbr_ptr[-1]]),
        np.concatenate([a.nbr_idx, b.nbr_idx + n]), np.repeat([0, 1], n),
    )
    verts = vertices_around(both, 300)
    for kwargs in ({}, {"nbr_ptr": None, "nbr_idx": None}):
        w = SkinningWeights.compute(
            verts, both.x, both.q, both.radii, nbr_ptr=kwargs.get("nbr_ptr", both.nbr_ptr),
            nbr_idx=kwargs.get("nbr_idx", both.nbr_idx), body=both.body,
        )
        bodies = both.body[w.indices]
        assert np.all(bodies == bodies[:, :1])


@pytest.mark.parametrize("bad", [{"influences": 0}, {"falloff": 0.0}, {"falloff": float("nan")}])
def test_bad_weight_arguments(graph, bad):
    with pytest.raises(InputError):
        SkinningWeights.from_graph(vertices_around(graph, 5), graph, **bad)


def test_skinning_settings_validate():
    with pytest.raises(InputError, match="method"):
        SkinningSettings(method="spline")
    with pytest.raises(InputError, match="influences"):
        SkinningSettings(influences=0)


# --------------------------------------------------------------------------- per frame
@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_identity_at_rest(weights, graph, method):
    out = skin(method, weights, graph.x, graph.q)
    np.testing.assert_allclose(out, weights.rest_vertices, rtol=0, atol=1e-14)


@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_identity_at_rest_through_world_matrix(graph, method):
    """World → local through the inverse object matrix gives back the local vertices."""
    m = np.diag([2.0, 0.5, 3.0, 1.0])
    m[:3, :3] = quat_to_matrix_np(random_rotation(4)) @ m[:3, :3]
    m[:3, 3] = [10.0, -3.0, 7.0]
    local = np.random.default_rng(0).normal(size=(50, 3)) * 0.1
    world = local @ m[:3, :3].T + m[:3, 3]
    g = ParticleGraph(graph.x + m[:3, 3], graph.q, graph.radii, graph.m, graph.nbr_ptr, graph.nbr_idx, graph.body)
    w = SkinningWeights.from_graph(world, g)
    out = skin(method, w, g.x, g.q, to_local=np.linalg.inv(m))
    np.testing.assert_allclose(out, local, rtol=0, atol=1e-13)


@pytest.mark.parametrize("method", ["lbs", "dqs"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rigid_motion_is_exact(weights, graph, method, seed):
    r = random_rotation(seed)
    rm = quat_to_matrix_np(r)
    t = np.array([0.3, -2.0, 5.0]) * (seed + 1)
    x = graph.x @ rm.T + t
    q = quat_multiply_np(np.broadcast_to(r, graph.q.shape), graph.q)
    q[seed::3] *= -1.0  # q and -q are the same orientation
    out = skin(method, weights, x, q)
    np.testing.assert_allclose(out, weights.rest_vertices @ rm.T + t, rtol=0, atol=1e-12)


@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_kernels_match_naive_reference(weights, graph, method):
    rng = np.random.default_rng(7)
    x = graph.x + rng.normal(scale=0.02, size=graph.x.shape)
    q = quat_multiply_np(np.array([axis_angle_to_quat_np(rng.normal(size=3), a)
                                   for a in rng.uniform(0, 2.5, graph.particle_count)]), graph.q)
    ref = naive_skin(weights, x, q, method)
    np.testing.assert_allclose(skin(method, weights, x, q), ref, rtol=0, atol=1e-12)
    out32 = np.empty(ref.shape, dtype=np.float32)
    skin(method, weights, x, q, out=out32)
    np.testing.assert_allclose(out32, ref, atol=1e-6)


@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_floors_lift_each_vertex_or_the_whole_mesh(weights, graph, method):
    """Each vertex below a floor moves onto it along its normal, the others stay; ``whole``
    moves every vertex by the one translation that puts the lowest on it (in local coordinates
    through ``to_local``)."""
    rng = np.random.default_rng(3)
    x = graph.x + rng.normal(scale=0.02, size=graph.x.shape)
    q = graph.q
    m = np.eye(4)
    m[:3, :3] = quat_to_matrix_np(random_rotation(5)) * 2.0
    m[:3, 3] = [1.0, -2.0, 0.5]
    to_local = np.linalg.inv(m)
    world = skin(method, weights, x, q)
    normal = np.array([0.2, 0.1, 1.0]) / np.linalg.norm([0.2, 0.1, 1.0])
    height = float(np.median(world @ normal))  # half the vertices are below it
    floors = np.array([[*normal, height]])
    below = world @ normal < height
    want = world + np.maximum(height - world @ normal, 0.0)[:, None] * normal
    got = skin(method, weights, x, q, floors=floors, to_local=to_local) @ m[:3, :3].T + m[:3, 3]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert below.sum() > 3 and np.all(got @ normal >= height - 1e-12)
    whole = skin(method, weights, x, q, floors=floors, to_local=to_local, whole=True)
    whole = whole @ m[:3, :3].T + m[:3, 3]
    shift = (height - (world @ normal).min()) * normal
    np.testing.assert_allclose(whole, world + shift, rtol=0, atol=1e-12)
    floating = np.array([[*normal, (world @ normal).min() - 1.0]])  # nothing below: unchanged
    np.testing.assert_allclose(skin(method, weights, x, q, floors=floating, whole=True), world,
                               rtol=0, atol=0)
    with pytest.raises(InputError, match="floors"):
        skin(method, weights, x, q, floors=np.array([[0.0, 0.0, np.nan, 0.0]]))


def test_frame_shape_is_checked(weights, graph):
    with pytest.raises(InputError, match="particles"):
        skin_lbs(weights, graph.x[:-1], graph.q[:-1])
    with pytest.raises(InputError, match="method"):
        skin("nope", weights, graph.x, graph.q)


# --------------------------------------------------------------------------- twist
def tube(length=1.0, radius=0.1, rings=41, segments=24):
    """Closed tube along x (rings + two cap centres), consistently oriented triangles."""
    xs = np.linspace(0.0, length, rings)
    ang = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([np.zeros_like(ang), radius * np.cos(ang), radius * np.sin(ang)], axis=1)
    verts = np.concatenate([ring + [x, 0, 0] for x in xs] + [[[0.0, 0, 0], [length, 0, 0]]])
    faces = []
    for r in range(rings - 1):
        for s in range(segments):
            a, b = r * segments + s, r * segments + (s + 1) % segments
            c, d = a + segments, b + segments
            faces += [(a, c, b), (b, c, d)]
    c0, c1 = len(verts) - 2, len(verts) - 1
    last = (rings - 1) * segments
    for s in range(segments):
        faces.append((c0, s, (s + 1) % segments))
        faces.append((c1, last + (s + 1) % segments, last + s))
    return verts, np.array(faces)


def volume(verts, faces):
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    return abs(float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0))


def test_dqs_keeps_volume_under_twist_where_lbs_loses_it():
    verts, faces = tube()
    n = 6
    px = np.stack([np.linspace(0.05, 0.95, n), np.zeros(n), np.zeros(n)], axis=1)
    pq = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    radii = np.tile([0.09, 0.1, 0.1], (n, 1))
    ptr = np.array([0] + [1 if i in (0, n - 1) else 2 for i in range(n)]).cumsum()
    nidx = np.concatenate([[j for j in (i - 1, i + 1) if 0 <= j < n] for i in range(n)])
    g = ParticleGraph(px, pq, radii, np.ones(n), ptr, nidx, np.zeros(n, dtype=np.int64))
    w = SkinningWeights.from_graph(verts, g)  # default falloff: LBS loses ~10 %, DQS ~0.2 %
    v0 = volume(verts, faces)
    assert v0 > 0
    angles = np.linspace(0.0, 1.5 * np.pi, n)  # 270° over the tube
    q = np.array([axis_angle_to_quat_np([1.0, 0, 0], a) for a in angles])
    v_lbs = volume(skin_lbs(w, px, q), faces)
    v_dqs = volume(skin_dqs(w, px, q), faces)
    loss_lbs, loss_dqs = 1 - v_lbs / v0, 1 - v_dqs / v0
    assert loss_lbs > 0.05, loss_lbs
    assert abs(loss_dqs) < 0.01, loss_dqs
    # DQS keeps every vertex at its distance from the twist axis
    r_dqs = np.linalg.norm(skin_dqs(w, px, q)[:, 1:], axis=1)
    np.testing.assert_allclose(r_dqs, np.linalg.norm(verts[:, 1:], axis=1), atol=1e-12)


def test_chunked_weights_match_one_chunk(graph, monkeypatch):
    import opd_core.skinning as sk

    verts = vertices_around(graph, 500, seed=9)
    whole = SkinningWeights.from_graph(verts, graph)
    monkeypatch.setattr(sk, "_CHUNK", 64)
    chunked = SkinningWeights.from_graph(verts, graph)
    np.testing.assert_array_equal(chunked.indices, whole.indices)
    np.testing.assert_array_equal(chunked.weights, whole.weights)
