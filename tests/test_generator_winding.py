"""The fast (hierarchical) winding numbers agree with the exact sum, on soups and holes too."""

from pathlib import Path

import numpy as np
import pytest

from opd_core.generator.winding import WindingField, winding_numbers_exact
from opd_core.meshio import load_mesh
from test_generator_common import icosphere

DATA = Path(__file__).parent / "data"


@pytest.mark.parametrize("name", ["bunny.ply", "suzanne.ply", "teapot.stl"])
def test_fast_matches_exact(name):
    mesh = load_mesh(DATA / name)
    lo, hi = mesh.bounds
    pts = lo + np.random.default_rng(1).random((300, 3)) * (hi - lo) * 1.2 - 0.1 * (hi - lo)
    fast = WindingField(mesh.vertices, mesh.faces)(pts)
    exact = winding_numbers_exact(mesh.vertices, mesh.faces, pts)
    assert np.max(np.abs(fast - exact)) < 0.05
    assert np.array_equal(np.abs(fast) > 0.5, np.abs(exact) > 0.5)


def test_sphere_inside_outside_inverted_and_overlapping():
    v, f = icosphere(3)
    field = WindingField(v, f)
    pts = np.array([[0, 0, 0], [0.5, 0.3, -0.2], [1.5, 0, 0], [0, 0, -3]], float)
    w = field(pts)
    # first-order far field with beta = 2: a few per cent off deep inside, exact near faces
    assert np.allclose(w, [1, 1, 0, 0], atol=0.05)
    assert np.allclose(WindingField(v, f[:, ::-1])(pts), [-1, -1, 0, 0], atol=0.05)
    exact = winding_numbers_exact(v, f, pts)
    assert np.allclose(exact, [1, 1, 0, 0], atol=1e-9)
    both = WindingField(np.concatenate([v, v * 0.5]), np.concatenate([f, f + len(v)]))
    assert np.isclose(both(pts[:1])[0], 2.0, atol=0.1)
    assert both.inside(pts).tolist() == [True, True, False, False]


def test_open_hemisphere_reads_half_near_the_cut():
    v, f = icosphere(3)
    keep = v[f].mean(axis=1)[:, 2] > 0
    w = WindingField(v, f[keep])(np.array([[0.0, 0.0, 0.0]]))
    assert 0.4 < w[0] < 0.6


def test_many_points_and_large_batches():
    v, f = icosphere(4)
    pts = np.random.default_rng(0).uniform(-1.2, 1.2, (100_000, 3))
    inside = WindingField(v, f).inside(pts)
    r = np.linalg.norm(pts, axis=1)
    clear = np.abs(r - 1.0) > 0.01
    assert np.array_equal(inside[clear], r[clear] < 1.0)


@pytest.mark.parametrize("name", ["bunny.ply", "Duck.glb"])
def test_cached_grid_answers_like_the_winding_number(name):
    from opd_core.generator.inside import InsideGrid

    mesh = load_mesh(DATA / name)
    lo, hi = mesh.bounds
    field = WindingField(mesh.vertices, mesh.faces)
    grid = InsideGrid(field, lo, hi, 0.03 * np.linalg.norm(hi - lo))
    pts = lo - 0.05 * (hi - lo) + np.random.default_rng(2).random((50_000, 3)) * 1.1 * (hi - lo)
    fast = grid.inside(pts)
    assert grid.exact_evaluations < 0.5 * len(pts)  # most answers come from the cache
    assert np.array_equal(fast, field.inside(pts))
