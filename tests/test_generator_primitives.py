"""Primitives built in code: what the graph of each shape must look like."""

import numpy as np
import pytest

from opd_core.generator.winding import WindingField
from test_generator_common import box, check_graph, generate, grid_sheet, icosphere, merge, torus

N = 400


@pytest.fixture(scope="module")
def sphere():
    v, f = icosphere(3)
    return v, f, generate(v, f, num_candidate_centers=N)


def test_sphere_fills_the_volume(sphere):
    v, f, g = sphere
    check_graph(g, v, f)
    s = g.meta["stats"]
    assert abs(g.particle_count - N) <= 0.02 * N
    assert g.body_count == 1 and not g.meta["warnings"]
    # the volume, not the surface: centres spread over radii like a uniform ball (r³ uniform)
    r = np.linalg.norm(g.x, axis=1)
    assert np.median(r) < 0.85 and r.min() < 0.35
    assert s["coverage_interior"] > 0.9 and s["coverage"] > 0.85 and s["outside"] < 0.01
    assert 6 <= s["degree_mean"] <= 9
    assert np.all(g.degrees() >= 3)
    # masses: density × ellipsoid volume, about the mass of the ball
    assert 0.95 < g.m.sum() / (1000.0 * s["mesh_volume"]) < 1.1
    assert abs(s["mesh_volume"] - 4 / 3 * np.pi * 0.986) < 0.1  # icosphere(3) is a bit smaller


def test_box_and_torus():
    for v, f in (box((1.0, 2.0, 3.0)), torus()):
        g = generate(v, f, num_candidate_centers=N)
        check_graph(g, v, f)
        assert g.body_count == 1 and not g.meta["warnings"]
        s = g.meta["stats"]
        assert s["coverage_interior"] > 0.9 and s["coverage"] > 0.8 and s["outside"] < 0.01
        assert 0.95 < g.m.sum() / (1000.0 * s["mesh_volume"]) < 1.1


def test_box_faces_are_flat():
    """The surface cells' ellipsoids touch the faces and stop there: along each axis the
    particles reach exactly the box's face, the particles on a face touch it, and they carry
    the face's normal. (Moment-matched ellipsoids poked up to 37 % of a cell through the
    faces by different amounts: the box landed on its lowest bump and tipped.)"""
    size = np.array([1.0, 2.0, 3.0])
    v, f = box(tuple(size))
    g = generate(v, f, num_candidate_centers=N)
    rot = g.rotation_matrices()
    shape = np.einsum("nij,nj,nkj->nik", rot, g.radii**2, rot)
    on_face = np.linalg.norm(g.normal, axis=1) > 0
    assert on_face.sum() > 0.3 * g.particle_count
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            reach = g.x @ n + np.sqrt(np.einsum("i,nij,j->n", n, shape, n))
            assert np.isclose(reach.max(), size[axis] / 2, rtol=0, atol=1e-9 * size.max())
            mine = on_face & np.all(np.isclose(g.normal, n, atol=1e-9), axis=1)
            assert mine.sum() >= 2
            # (a cell that owns only a sliver of the face grows at most 1.5× towards it)
            touching = np.isclose(reach[mine], size[axis] / 2, rtol=0, atol=1e-9 * size.max())
            assert touching.mean() >= 0.9, (axis, sign, touching.mean())
    # every normal is one of the six face normals
    assert np.allclose(np.sort(np.abs(g.normal[on_face]), axis=1), [0.0, 0.0, 1.0], atol=1e-9)


def test_edges_do_not_jump_between_two_prongs():
    # a fork: two prongs 0.2 wide with a 0.1 gap, joined by a base at y < 0
    fork = merge(box((0.5, 0.2, 0.2), centre=(0, -0.1, 0)), box((0.2, 1.0, 0.2), centre=(-0.15, 0.5, 0)),
                 box((0.2, 1.0, 0.2), centre=(0.15, 0.5, 0)))
    g = generate(*fork, num_candidate_centers=N)
    check_graph(g, *fork)
    res = g.meta["resolved"]
    assert res["max_distance_neighbors"] > 0.1 + 2 * 0.02  # long enough to reach across the gap
    assert g.meta["stats"]["rejected_empty_space"] > 0
    e = g.edges()
    up = (g.x[e[:, 0], 1] > 0.05) & (g.x[e[:, 1], 1] > 0.05)
    across = np.sign(g.x[e[:, 0], 0]) != np.sign(g.x[e[:, 1], 0])
    assert not np.any(up & across)
    assert g.body_count == 1 and not g.meta["warnings"]


def test_thin_plate_gets_flat_ellipsoids():
    v, f = box((1.0, 1.0, 0.02))
    g = generate(v, f, num_candidate_centers=N)
    check_graph(g, v, f)
    assert g.body_count == 1
    r = g.radii  # largest first
    assert np.median(r[:, 2] / r[:, 0]) < 0.5
    # the thin axis is the plate normal (z)
    thin_axis = g.rotation_matrices()[:, :, 2]
    assert np.median(np.abs(thin_axis[:, 2])) > 0.9
    assert np.all(np.abs(g.x[:, 2]) < 0.01)
    # each particle spans the plate's thickness exactly; the dimples between the tangent
    # points near its faces leave some of the plate uncovered
    rot = g.rotation_matrices()
    thick = np.sqrt(np.einsum("nij,nj,nkj->nik", rot, g.radii**2, rot)[:, 2, 2])
    assert np.allclose(np.abs(g.x[:, 2]) + thick, 0.01, atol=1e-9)
    assert g.meta["stats"]["coverage_interior"] > 0.85 and g.meta["stats"]["outside"] < 0.01


def test_two_touching_boxes_are_one_body_and_separated_boxes_two():
    a = box((1, 1, 1))
    touching = merge(a, box((1, 1, 1), centre=(1.0, 0, 0)))
    g = generate(*touching, num_candidate_centers=N)
    check_graph(g, *touching)
    assert g.body_count == 1 and not g.meta["warnings"]
    # edges do cross the contact face
    e = g.edges()
    side = g.x[:, 0] > 0.5
    assert np.any(side[e[:, 0]] != side[e[:, 1]])

    apart = merge(a, box((1, 1, 1), centre=(1.6, 0, 0)))
    g = generate(*apart, num_candidate_centers=N, max_distance_neighbors=1.0)
    check_graph(g, *apart)
    assert g.body_count == 2
    side = g.x[:, 0] > 0.8
    assert np.array_equal(g.body == g.body[side][0], side)
    counts = np.bincount(g.body)
    assert abs(counts[0] - counts[1]) < 0.1 * N


def test_open_sheet_gives_one_layer_of_flat_ellipsoids():
    v, f = grid_sheet()
    g = generate(v, f, num_candidate_centers=150)
    check_graph(g, v, f)
    s = g.meta["stats"]
    assert s["sheet_particles"] == g.particle_count >= 140
    assert np.allclose(g.x[:, 2], 0.0, atol=1e-12)  # one layer, on the sheet
    normal = g.rotation_matrices()[:, :, 2]
    assert np.allclose(np.abs(normal[:, 2]), 1.0, atol=1e-6)
    assert np.all(g.radii[:, 2] < 0.5 * g.radii[:, 1])
    assert g.body_count == 1 and s["coverage"] > 0.9


def test_imperfect_geometry_is_handled_not_an_error():
    v, f = box((1, 1, 1))
    base = generate(v, f, num_candidate_centers=N)
    # duplicate vertices, a zero-area face, inverted normals, a non-manifold fin on an edge
    v2 = np.concatenate([v, v[:3], [[0.5, 0.5, 1.5]]])
    f2 = np.concatenate([f[:, ::-1], [[8, 9, 9], [0, 0, 0], [1, 3, 11]]])
    g = generate(v2, f2, num_candidate_centers=N)
    assert g.particle_count >= 0.95 * base.particle_count
    assert g.body_count == 1
    vol = g.meta["stats"]["mesh_volume"]
    assert abs(vol - 1.0) < 0.03
    wf = WindingField(v2, f2)
    assert wf.inside(g.x[g.radii[:, 2] > 0.2 * g.radii[:, 0]]).all()


def test_split_and_isolated_particles_are_warned_with_a_location():
    from opd_core.generator import GeneratorSettings, GeneratorWarning, generate_graph

    v, f = box((1, 1, 1), centre=(10.0, 0, 0))
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        g = generate_graph(v, f, GeneratorSettings(num_candidate_centers=60, max_num_neighbors=1))
    assert caught and all(issubclass(w.category, GeneratorWarning) for w in caught)
    assert [str(w.message) for w in caught] == g.meta["warnings"]
    assert g.body_count >= 30  # pairs at most
    split = [w for w in g.meta["warnings"] if "split into" in w]
    assert len(split) == 1 and " m;" in split[0] and "near (" in split[0]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        g = generate_graph(v, f, GeneratorSettings(num_candidate_centers=60, max_distance_neighbors=1e-3))
    assert any("has no neighbour" in str(w.message) for w in caught)
    assert g.edge_count == 0 and g.body_count == g.particle_count
    first = g.meta["warnings"][0]
    i = int(first.split()[1])
    where = first.split(" at (")[1].split(")")[0]
    assert np.allclose([float(c) for c in where.split(",")], g.x[i], rtol=1e-3, atol=1e-3)
    assert any("more isolated" in w for w in g.meta["warnings"])


def test_plate_thinner_than_the_sampling_becomes_one_sheet_layer():
    v, f = box((1.0, 1.0, 1e-4))
    g = generate(v, f, num_candidate_centers=120)
    check_graph(g, v, f)
    assert g.meta["stats"]["sheet_particles"] == g.particle_count
    # top and bottom faces merge into one layer on the mid-plane, not two
    assert np.all(np.abs(g.x[:, 2]) < 1e-4)
    assert g.body_count == 1 and g.meta["stats"]["coverage"] > 0.9


def test_box_with_an_attached_open_flag_is_one_body():
    sv, sf = grid_sheet(10, 1.0)
    flag = (sv[:, [2, 0, 1]] + [0.0, 0.1, 0.0], sf)  # the plane x = 0, from inside the box outwards
    mesh = merge(box((0.4, 0.4, 0.4)), flag)
    g = generate(*mesh, num_candidate_centers=300)
    check_graph(g, *mesh)
    s = g.meta["stats"]
    assert 0.3 * g.particle_count < s["sheet_particles"] < 0.8 * g.particle_count
    outside_box = g.x[:, 1] > 0.25
    assert np.allclose(g.x[outside_box, 0], 0.0, atol=1e-9)  # the flag's particles lie on it
    assert g.body_count == 1 and not g.meta["warnings"]
