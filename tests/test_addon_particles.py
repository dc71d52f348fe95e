"""The particles kept with an object (blender_addon/particles.py) and the preview's axis points
(opd_core.preview.axis_points), without Blender: the reuse key notices every input that shapes
the particles, a stored graph comes back bit-identical, the axis points rebuild each ellipsoid."""

from __future__ import annotations

import types

import numpy as np
import pytest

from blender_scripts import harness
from opd_core.errors import InputError
from opd_core.graph import ParticleGraph
from opd_core.preview import axis_point_links, axis_points
from opd_core.quaternion import quat_to_matrix_np

particles = harness.addon_module("particles")


def _inputs():
    rng = np.random.default_rng(3)
    vertices = rng.normal(size=(20, 3))
    faces = rng.integers(0, 20, size=(30, 3))
    matrix = np.eye(4)
    matrix[:3, 3] = (0.5, -1.0, 2.0)
    settings = {"max_radius": None, "num_candidate_centers": 300, "max_distance_neighbors": None,
                "max_num_neighbors": None, "seed": 0, "density": 1000.0}
    return vertices, faces, matrix, settings, "0.1.0"


def test_particle_key_is_the_same_for_the_same_inputs():
    a = _inputs()
    b = [x.copy() if isinstance(x, (np.ndarray, dict)) else x for x in _inputs()]
    assert particles.particle_key(*a) == particles.particle_key(*b)


@pytest.mark.parametrize("change", ["vertex", "face", "matrix", "setting", "version", "float32 round-off"])
def test_particle_key_changes_with_anything_that_shapes_the_particles(change):
    vertices, faces, matrix, settings, version = _inputs()
    before = particles.particle_key(vertices, faces, matrix, settings, version)
    if change == "vertex":
        vertices[7, 2] += 1e-9
    elif change == "face":
        faces[[0, 1]] = faces[[1, 0]]
    elif change == "matrix":
        matrix[0, 3] += 1e-9
    elif change == "setting":
        settings = {**settings, "density": 999.0}
    elif change == "version":
        version = "0.2.0"
    else:
        vertices = vertices.astype(np.float32).astype(np.float64) + 1e-7
    assert particles.particle_key(vertices, faces, matrix, settings, version) != before


def _graph() -> ParticleGraph:
    rng = np.random.default_rng(5)
    n = 6
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1)[:, None]
    ptr = np.array([0, 1, 3, 5, 6, 6, 6])
    idx = np.array([1, 0, 2, 1, 3, 2])
    normal = np.zeros((n, 3))
    normal[2] = (0.0, 0.6, 0.8)
    return ParticleGraph(x=rng.normal(size=(n, 3)), q=q, radii=rng.uniform(0.1, 0.3, (n, 3)),
                         m=rng.uniform(1, 2, n), nbr_ptr=ptr, nbr_idx=idx, body=np.array([0, 0, 0, 0, 1, 2]),
                         meta={"stats": {"seconds": 1.25, "total_mass": 9.0}, "warnings": ["isolated"]},
                         normal=normal)


class _Opd(dict):
    """Stands in for ``obj.opd``: ID properties by key, RNA properties as attributes."""


def test_a_stored_graph_comes_back_bit_identical_and_only_for_its_key():
    graph = _graph()
    obj = types.SimpleNamespace(opd=_Opd())
    particles.store_graph(obj, graph, "key-1", {"density": 1000.0})
    assert particles.stored_key(obj) == "key-1"
    assert obj.opd.particle_count == 6 and obj.opd.particle_bodies == 3
    assert obj.opd.particle_mass == 9.0 and obj.opd.generate_seconds == 1.25
    back = particles.stored_graph(obj, "key-1")
    for name in ("x", "q", "radii", "m", "normal", "nbr_ptr", "nbr_idx", "body"):
        got, want = getattr(back, name), getattr(graph, name)
        assert got.dtype == want.dtype and got.shape == want.shape and got.tobytes() == want.tobytes(), name
    assert back.meta == graph.meta
    assert particles.stored_graph(obj, "key-2") is None  # inputs changed: generate again
    particles.clear(obj)
    assert particles.stored_key(obj) == "" and particles.any_stored_graph(obj) is None


def test_a_store_of_another_layout_version_is_ignored_not_misread():
    obj = types.SimpleNamespace(opd=_Opd(graph={"version": particles.STORE_VERSION + 1, "key": "k"}))
    assert particles.stored_key(obj) == "" and particles.stored_graph(obj, "k") is None


def test_axis_points_rebuild_each_ellipsoid():
    graph = _graph()
    pts = axis_points(graph.x, graph.q, graph.radii)
    n = graph.particle_count
    assert pts.shape == (3 * n, 3)
    links = axis_point_links(graph.radii)
    centre = pts[links["centre"]]
    a = pts[links["tip_a"][:n]] - centre
    b = pts[links["tip_b"][:n]] - centre
    c = np.cross(a, b)
    c *= (links["radius_c"][:n] / np.linalg.norm(c, axis=1))[:, None]
    rebuilt = np.stack([a, b, c], axis=2)  # columns: the scaled axes
    want = quat_to_matrix_np(graph.q) * graph.radii[:, None, :]
    np.testing.assert_allclose(rebuilt, want, atol=1e-6)  # radius_c is float32
    np.testing.assert_array_equal(centre, graph.x)
    # tips point at themselves: every index stays inside the points
    assert links["tip_a"].max() < 3 * n and links["tip_b"].max() < 3 * n


def test_axis_points_of_many_frames_at_once():
    graph = _graph()
    frames_x = np.stack([graph.x, graph.x + 1.0])
    frames_q = np.stack([graph.q, graph.q])
    pts = axis_points(frames_x, frames_q, graph.radii)
    assert pts.shape == (2, 18, 3)
    np.testing.assert_allclose(pts[1] - pts[0], 1.0)


def test_axis_points_say_which_shapes_disagree():
    graph = _graph()
    with pytest.raises(InputError, match=r"radii \(5, 3\)"):
        axis_points(graph.x, graph.q, graph.radii[:5])
