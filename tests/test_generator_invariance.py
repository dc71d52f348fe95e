"""Moving or scaling the mesh moves or scales the graph exactly; rotating keeps its statistics;
the same input gives bit-identical output."""

from pathlib import Path

import numpy as np
import pytest

from opd_core.meshio import load_mesh
from opd_core.quaternion import axis_angle_to_quat_np, quat_to_matrix_np
from test_generator_common import generate

DATA = Path(__file__).parent / "data"
N = 600


@pytest.fixture(scope="module")
def duck():
    mesh = load_mesh(DATA / "Duck.glb")
    v, f = np.array(mesh.vertices), np.array(mesh.faces)
    return v, f, generate(v, f, num_candidate_centers=N, seed=3)


def _same_topology(a, b):
    assert np.array_equal(a.nbr_ptr, b.nbr_ptr)
    assert np.array_equal(a.nbr_idx, b.nbr_idx)
    assert np.array_equal(a.body, b.body)


def _same_orientation(a, b):
    # same frame up to the sign of q (both are w >= 0 normalised, so compare matrices)
    assert np.allclose(a.rotation_matrices(), b.rotation_matrices(), atol=1e-7)


def test_deterministic(duck):
    v, f, g = duck
    again = generate(v, f, num_candidate_centers=N, seed=3)
    for name in ("x", "q", "radii", "m", "nbr_ptr", "nbr_idx", "body"):
        assert np.array_equal(getattr(g, name), getattr(again, name)), name
    other = generate(v, f, num_candidate_centers=N, seed=4)
    assert not np.array_equal(other.x, g.x)


@pytest.mark.parametrize("shift", [(0.5, -1.25, 2.0), (1000.0, 0.0, -250.0)])
def test_translation_moves_the_graph(duck, shift):
    v, f, g = duck
    moved = generate(v + np.array(shift), f, num_candidate_centers=N, seed=3)
    _same_topology(g, moved)
    size = np.ptp(v, axis=0).max()
    assert np.allclose(moved.x, g.x + shift, rtol=0, atol=1e-9 * (size + np.abs(shift).max()))
    assert np.allclose(moved.radii, g.radii, rtol=1e-7)
    assert np.allclose(moved.m, g.m, rtol=1e-6)
    _same_orientation(g, moved)


@pytest.mark.parametrize("factor", [0.01, 2.0, 100.0])
def test_uniform_scaling_scales_the_graph(duck, factor):
    v, f, g = duck
    scaled = generate(v * factor, f, num_candidate_centers=N, seed=3)
    _same_topology(g, scaled)
    assert np.allclose(scaled.x, g.x * factor, rtol=1e-9, atol=1e-9 * factor)
    assert np.allclose(scaled.radii, g.radii * factor, rtol=1e-9)
    assert np.allclose(scaled.m, g.m * factor**3, rtol=1e-8)
    _same_orientation(g, scaled)
    for key in ("max_radius", "max_distance_neighbors", "spacing"):
        assert np.isclose(scaled.meta["resolved"][key], g.meta["resolved"][key] * factor, rtol=1e-9)


def test_rotation_keeps_the_statistics(duck):
    v, f, g = duck
    rot = quat_to_matrix_np(axis_angle_to_quat_np(np.array([1.0, 2.0, -0.5]), 0.9))
    turned = generate(v @ rot.T, f, num_candidate_centers=N, seed=3)
    a, b = g.meta["stats"], turned.meta["stats"]
    assert abs(a["particles"] - b["particles"]) <= 0.03 * a["particles"]
    assert abs(a["edges"] - b["edges"]) <= 0.03 * a["edges"]
    assert abs(a["degree_mean"] - b["degree_mean"]) <= 0.03 * a["degree_mean"]
    assert abs(a["coverage"] - b["coverage"]) < 0.02
    assert abs(a["outside"] - b["outside"]) < 0.02
    assert abs(a["mesh_volume"] / b["mesh_volume"] - 1) < 0.03
    assert a["components"] == b["components"] == 1
    # the same mass distribution: radius of gyration about the centre of mass
    def gyration(graph):
        c = np.average(graph.x, axis=0, weights=graph.m)
        return np.sqrt(np.average(((graph.x - c) ** 2).sum(1), weights=graph.m))

    assert abs(gyration(g) / gyration(turned) - 1) < 0.03
    assert abs(g.m.sum() / turned.m.sum() - 1) < 0.03
    assert abs(np.median(g.radii) / np.median(turned.radii) - 1) < 0.03


def test_bit_identical_with_one_thread(tmp_path):
    """Parallel kernels and k-d tree queries answer each point on its own: thread count is moot."""
    import os
    import subprocess
    import sys

    from opd_core.graph import ParticleGraph

    mesh = DATA / "teapot.stl"
    here = generate(*(lambda m: (m.vertices, m.faces))(load_mesh(mesh)), num_candidate_centers=300)
    out = tmp_path / "one_thread.npz"
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1",
               PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    subprocess.run([sys.executable, "-m", "opd_core", "generate", str(mesh), "-o", str(out),
                    "--num-candidate-centers", "300"], check=True, env=env, capture_output=True, timeout=180)
    there = ParticleGraph.load(out)
    for name in ("x", "q", "radii", "m", "nbr_ptr", "nbr_idx", "body"):
        assert np.array_equal(getattr(here, name), getattr(there, name)), name
