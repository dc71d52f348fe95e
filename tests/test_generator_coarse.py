"""Coarse requests are not dead ends: a ``max_radius`` about the body's size or larger gives the
coarsest graph that fits (down to one particle) and a warning, and that graph simulates."""

from __future__ import annotations

import re
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest

from opd_core.errors import InputError
from opd_core.generator import GeneratorSettings, GeneratorWarning, generate_graph
from opd_core.generator.coarse import hull_planes
from opd_core.generator.winding import WindingField
from opd_core.meshio import load_mesh
from test_generator_common import box, generate, grid_sheet

DATA = Path(__file__).parent / "data"


def _diagonal(v: np.ndarray) -> float:
    return float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))


def _support(g, direction: np.ndarray) -> np.ndarray:
    """(N,) how far each ellipsoid reaches from its centre along the unit ``direction``."""
    rot = g.rotation_matrices()
    local = np.einsum("nji,j->ni", rot, direction)
    return np.sqrt(np.sum((local * g.radii) ** 2, axis=1))


@pytest.fixture(scope="module")
def bunny():
    m = load_mesh(DATA / "bunny.ply")
    return m.vertices, m.faces


def test_bunny_with_a_radius_ten_times_its_size_is_one_particle_and_a_warning(bunny):
    v, f = bunny
    requested = 10 * _diagonal(v)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        g = generate_graph(v, f, GeneratorSettings(max_radius=requested, density=800.0))
    assert g.particle_count == 1 and g.edge_count == 0 and g.body_count == 1
    # the warning names the requested radius, the one used, and the fix; it is also raised
    [message] = g.meta["warnings"]
    assert [str(w.message) for w in caught if issubclass(w.category, GeneratorWarning)] == [message]
    used = g.meta["resolved"]["max_radius"]
    assert used == pytest.approx(g.radii.max())
    assert f"max_radius = {requested:g} m" in message and f"max_radius {used:.3g} m" in message
    fix = float(re.search(r"give max_radius <= ([0-9.e+-]+) m", message).group(1))
    assert fix < used < requested
    # the suggested radius gives more than one particle, without this warning
    finer = generate(v, f, max_radius=fix)
    assert finer.particle_count > 1 and not any("coarsest" in w for w in finer.meta["warnings"])
    # the particle sits at the solid's centroid, inside the mesh, and reaches past no plane of
    # the mesh's convex hull (so the body rests on the ground where the mesh would)
    field = WindingField(v, f)
    assert field.inside(g.x).all()
    points, normals = hull_planes(v)
    offset = np.einsum("pi,pi->p", points - g.x[0], normals)
    reach = np.array([_support(g, n)[0] for n in normals])
    assert np.all(reach <= offset + 1e-3 * _diagonal(v))
    assert reach.max() > 0.5 * offset[np.argmax(reach)]  # it fills the hull, not a speck in it
    # its mass is the solid's (density × the mesh's volume), not the ellipsoid's
    assert g.m[0] == pytest.approx(800.0 * g.meta["stats"]["mesh_volume"])
    assert 0.6 < g.meta["stats"]["coverage"] <= 1.0
    # the rotation is a proper one and the semi-axes are sorted, largest first
    assert np.linalg.det(g.rotation_matrices()[0]) == pytest.approx(1.0)
    assert np.all(np.diff(g.radii[0]) <= 0)


def _meshes():
    out = {name: (load_mesh(DATA / name).vertices, load_mesh(DATA / name).faces)
           for name in ("bunny.ply", "suzanne.ply", "Duck.glb", "fandisk.obj", "teapot.stl")}
    out["box_1cm"] = box((0.01, 0.01, 0.01))
    out["thin_plate"] = box((1.0, 1.0, 0.02))
    out["foil"] = box((1.0, 1.0, 1e-4))
    out["bar"] = box((1.0, 0.05, 0.05))
    out["open_sheet"] = grid_sheet()
    return out


MESHES = _meshes()


@pytest.mark.parametrize("name", sorted(MESHES))
@pytest.mark.parametrize("factor", [1.0, 10.0, 1e6])
def test_any_mesh_with_a_radius_beyond_its_size_gives_a_graph(name, factor):
    v, f = MESHES[name]
    requested = factor * _diagonal(v)
    g = generate(v, f, max_radius=requested)
    g.validate(AssertionError)
    assert 1 <= g.particle_count <= 2
    assert np.all(g.radii <= g.meta["resolved"]["max_radius"] * (1 + 1e-12))
    assert g.radii.max() < _diagonal(v)  # the body's size, not the radius asked for
    coarse = [w for w in g.meta["warnings"] if "coarsest" in w]
    assert len(coarse) == 1 and f"max_radius = {requested:g} m" in coarse[0]
    assert g.m.sum() > 0 and np.isfinite(g.m).all()
    if g.meta["stats"]["mesh_volume"] > 0:
        # a solid: the one whole-solid particle, weighing what the solid weighs
        assert g.particle_count == 1
        assert g.m[0] == pytest.approx(g.meta["settings"]["density"] * g.meta["stats"]["mesh_volume"])
        assert WindingField(v, f).inside(g.x).all() or name in ("foil",)  # (a 0.1 mm foil's inside
        # test at its mid-plane is a coin toss; its centre is on that plane)
        assert np.abs(g.x - (v.min(axis=0) + v.max(axis=0)) / 2).max() < 0.3 * _diagonal(v)


def test_a_bar_longer_than_twice_the_radius_is_split_into_the_fewest_particles_that_fit():
    v, f = box((1.0, 0.05, 0.05))
    g = generate(v, f, max_radius=0.2)
    assert g.particle_count == 3  # 0.5 m of half-length, 0.2 m per particle
    assert np.all(g.radii <= 0.2 * (1 + 1e-12)) and g.body_count == 1
    [message] = [w for w in g.meta["warnings"] if "coarsest" in w]
    assert "3 particles" in message and "max_radius = 0.2 m" in message


def test_one_candidate_centre_is_the_whole_solid_particle_without_a_warning(bunny):
    v, f = bunny
    one = generate(v, f, num_candidate_centers=1)
    big = generate(v, f, max_radius=10.0)
    assert one.particle_count == 1 and not one.meta["warnings"]
    assert np.array_equal(one.x, big.x) and np.array_equal(one.radii, big.radii)


@pytest.mark.parametrize("value, words", [
    (float("nan"), "max_radius = nan is not finite"),
    (float("inf"), "max_radius = inf is not finite"),
    (0.0, "max_radius = 0.0 must be > 0"),
    (-0.5, "max_radius = -0.5 must be > 0"),
    ("big", "not a number"),
])
def test_radii_that_mean_nothing_are_still_errors(value, words):
    with pytest.raises(InputError) as info:
        GeneratorSettings(max_radius=value)
    assert words in str(info.value) and ";" in str(info.value)


def test_a_radius_for_too_many_particles_is_still_an_error():
    v, f = box()
    with pytest.raises(InputError, match="give a larger max_radius"):
        generate_graph(v, f, GeneratorSettings(max_radius=1e-4))


# ----------------------------------------------------------------------------- it simulates
def _drop(v, f, stiffness, substeps, frames=72, rotation=(0.0, 0.0, 0.0)):
    """Bake a body made of one particle dropped from 30 cm; per-frame world vertices and the
    particle's centre, orientation and radii."""
    from opd_core.bake import bake, load_particles
    from opd_core.pc2 import read_pc2
    from opd_core.scene import BodySpec, Scene, compose_matrix, euler_xyz_degrees_to_matrix
    from opd_core.solver import Ground, Material, SolverSettings

    mw = compose_matrix((0.0, 0.0, 0.3), euler_xyz_degrees_to_matrix(rotation))
    body = BodySpec("body", v, f, mw, material=Material(stiffness=stiffness),
                    generator=GeneratorSettings(max_radius=10 * _diagonal(v)))
    scene = Scene(solver=SolverSettings(fps=24.0, substeps=substeps), bodies=(body,), ground=Ground(),
                  frame_start=1, frame_end=frames)
    with tempfile.TemporaryDirectory() as tmp:
        result = bake(scene, tmp)
        particles = load_particles(result.particles_npz)
        local = np.array(read_pc2(result.pc2_paths["body"]).positions, np.float64)
    assert result.guard is None and result.frames_done == frames
    assert any("coarsest" in w for w in result.warnings)
    assert particles["x"].shape[1] == 1
    world = local @ mw[:3, :3].T + mw[:3, 3]
    return world, particles


def _lowest_support(particles) -> np.ndarray:
    from opd_core.quaternion import quat_to_matrix_np

    x, q, r = particles["x"][:, 0], particles["q"][:, 0], particles["radii"].reshape(-1, 3)[0]
    rot = quat_to_matrix_np(q)  # (F, 3, 3)
    return x[:, 2] - np.sqrt(np.sum((rot[:, 2, :] * r) ** 2, axis=1))


@pytest.mark.parametrize("substeps", [1, 4, 16])
def test_a_one_particle_soft_bunny_lands_and_rests_on_the_ground(bunny, substeps):
    v, f = bunny
    world, particles = _drop(v, f, stiffness=0.5, substeps=substeps, rotation=(90.0, 0.0, 0.0))
    size = _diagonal(v)
    centre = particles["x"][:, 0]
    speed = np.linalg.norm(np.diff(centre, axis=0), axis=1) * 24.0
    assert centre[-1, 2] < 0.1  # it fell
    assert speed[-24:].max() < 1e-3 * size  # and rests: under 1e-3 body sizes per second
    support = _lowest_support(particles)
    assert support[1:].min() > -0.05 * particles["radii"].max()  # never sinks into the ground
    # the skinned mesh rests on the ground: its lowest vertex within 1 % of its size
    assert abs(world[-1, :, 2].min()) < 0.01 * size


@pytest.mark.parametrize("substeps", [1, 4, 16])
def test_a_one_particle_rigid_box_lands_on_the_ground_and_stays_on_it(substeps):
    v, f = box((0.2, 0.1, 0.06))
    world, particles = _drop(v, f, stiffness=1.0, substeps=substeps)
    support = _lowest_support(particles)
    assert np.isfinite(world).all()
    assert support[1:].min() > -0.05 * particles["radii"].max()
    assert abs(support[-1]) < 1e-3 * _diagonal(v)  # on the ground, not above or in it
    # lying on its flat side: the centre at half the thickness, the skinned box on the ground
    assert particles["x"][-1, 0, 2] == pytest.approx(0.03, abs=1e-3)
    assert abs(world[-1, :, 2].min()) < 0.01 * _diagonal(v)


@pytest.mark.xfail(strict=True, reason=(
    "solver: a rigid body on one ellipsoid touches the ground at one point, where nothing resists "
    "rolling or turning about the normal; a fitted axis 1e-3 rad off the vertical leaves the box "
    "turning at 0.1 rad/s (a bunny rocks at 0.2-0.9 m/s after 4 s). Remove this mark when the "
    "contact solver damps it (issue 16, contacts at rest)"))
def test_a_one_particle_rigid_box_comes_to_rest():
    v, f = box((0.2, 0.1, 0.06))
    _, particles = _drop(v, f, stiffness=1.0, substeps=8)
    q = particles["q"][:, 0]
    turn = 2.0 * np.arccos(np.clip(np.abs(np.sum(q[1:] * q[:-1], axis=1)), 0.0, 1.0)) * 24.0
    assert turn[-24:].max() < 1e-3  # rad/s
