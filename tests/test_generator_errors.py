"""Bad input gets a clear InputError naming the input, the value and the fix."""

import numpy as np
import pytest

from opd_core.errors import InputError, OPDError
from opd_core.generator import GeneratorSettings, generate_graph
from test_generator_common import box


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"max_radius": 0.0}, "max_radius = 0.0 must be > 0"),
        ({"max_radius": -1.0}, "max_radius = -1.0 must be > 0"),
        ({"max_radius": float("nan")}, "max_radius"),
        ({"num_candidate_centers": 0}, "num_candidate_centers = 0 must be >= 1"),
        ({"num_candidate_centers": 2.5}, "not an integer"),
        ({"max_distance_neighbors": -0.1}, "max_distance_neighbors = -0.1 must be > 0"),
        ({"max_num_neighbors": 0}, "max_num_neighbors = 0 must be >= 1"),
        ({"density": 0.0}, "density = 0.0 must be > 0"),
        ({"density": "heavy"}, "not a number"),
        ({"seed": -1}, "seed = -1"),
        ({"seed": True}, "seed"),
    ],
)
def test_bad_settings(kwargs, words):
    with pytest.raises(InputError) as info:
        GeneratorSettings(**kwargs)
    assert words in str(info.value)
    assert ";" in str(info.value)  # a fix follows the problem


def test_good_settings_keep_their_values():
    s = GeneratorSettings(max_radius=2, num_candidate_centers=10.0, seed=5)
    assert s.max_radius == 2.0 and isinstance(s.max_radius, float)
    assert s.num_candidate_centers == 10 and isinstance(s.num_candidate_centers, int)


V, F = box()


@pytest.mark.parametrize(
    "vertices, faces, words",
    [
        (V, np.zeros((0, 3), np.int64), "no faces"),
        (np.where(np.arange(8)[:, None] == 3, np.nan, V), F, "vertex 3"),
        (np.where(np.arange(8)[:, None] == 5, np.inf, V), F, "not finite"),
        (np.ones_like(V) * 2.5, F, "same point"),
        (np.column_stack([np.arange(8.0), np.arange(8.0), np.arange(8.0)]), F, "zero area"),
        (V, F + 1, "outside 0..7"),
    ],
)
def test_bad_meshes(vertices, faces, words):
    with pytest.raises(InputError) as info:
        generate_graph(vertices, faces)
    assert words in str(info.value)


def test_mesh_too_small_for_one_particle_is_one_particle_and_a_warning():
    # (this was an error: "max_radius = 1 m is too large for this mesh"; see test_generator_coarse)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        g = generate_graph(V * 0.01, F, GeneratorSettings(max_radius=1.0))
    assert g.particle_count == 1
    msg = g.meta["warnings"][0]
    assert "max_radius = 1 m is about this mesh's size or larger" in msg and "give max_radius <=" in msg
    # the suggested radius gives more particles
    finer = float(msg.split("give max_radius <= ")[1].split(" m")[0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert generate_graph(V * 0.01, F, GeneratorSettings(max_radius=finer)).particle_count > 1


def test_too_many_particles_is_refused_quickly():
    with pytest.raises(InputError, match="more than"):
        generate_graph(V, F, GeneratorSettings(max_radius=1e-4))
    with pytest.raises(InputError, match="num_candidate_centers"):
        generate_graph(V, F, GeneratorSettings(num_candidate_centers=10**9))


def test_settings_must_be_settings():
    with pytest.raises(OPDError, match="GeneratorSettings"):
        generate_graph(V, F, {"max_radius": 1.0})
