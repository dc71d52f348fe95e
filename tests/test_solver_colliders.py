"""Static triangle-mesh colliders (opd_core.solver.colliders): resting, no tunnelling, friction,
lazy compilation, input validation, and a scene with a [[collider]] through the bake driver."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import solver_graphs as G
from solver_graphs import moved
from opd_core.errors import InputError
from opd_core.solver import Collider, Ground, Material, Model, SolverSettings, State, Simulator

RIGID = Material(stiffness=1.0)
ROOT = Path(__file__).resolve().parents[1]


def quad(half=1.0, height=0.0, rotation=None, **friction):
    """Two triangles, normal +z (before ``rotation``), the square |x|, |y| <= half at ``height``."""
    v = np.array([[-half, -half, 0.0], [half, -half, 0.0], [half, half, 0.0], [-half, half, 0.0]])
    if rotation is not None:
        v = v @ rotation.T
    v[:, 2] += height
    return Collider(v, np.array([[0, 1, 2], [0, 2, 3]]), **friction)


def slab_box(half=1.0, z0=0.3, z1=0.34):
    """A thin closed box mesh (outward normals), 4 cm thick."""
    v = np.array([[x, y, z] for z in (z0, z1) for y in (-half, half) for x in (-half, half)])
    f = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]])
    return Collider(v, f, static_friction=0.6, dynamic_friction=0.5)


def run(model, state, frames):
    sim = Simulator(model, model.settings)
    return [sim.step(state, f) for f in range(frames)]


def test_collider_validates_its_input():
    with pytest.raises(InputError, match="vertices"):
        Collider(np.zeros((2, 3)), [[0, 1, 1]])
    with pytest.raises(InputError, match="face index"):
        Collider(np.zeros((3, 3)), [[0, 1, 3]])
    with pytest.raises(InputError, match="static_friction"):
        Collider(np.eye(3), [[0, 1, 2]], static_friction=-1.0)
    with pytest.raises(InputError, match="not a Collider"):
        Model.build([G.box(1, 1, 1, 0.1)], RIGID, colliders=[object()])


def test_scene_without_colliders_does_not_use_the_stage():
    model = Model.build([G.box(1, 1, 1, 0.1)], RIGID, ground=Ground())
    assert model.stages()["colliders"] is False
    assert not hasattr(Simulator(model), "collider_plane")
    # in a fresh process: a scene without colliders compiles (or loads) none of the stage
    code = (
        "import solver_graphs as G\n"
        "from opd_core.solver import Ground, Material, Model, Simulator, State\n"
        "from opd_core.solver import colliders as CO\n"
        "m = Model.build([G.box(2, 1, 1, 0.1)], Material(stiffness=1.0), ground=Ground())\n"
        "sim = Simulator(m); sim.compile(); sim.step(State.rest(m), 0)\n"
        "ks = (CO.collider_planes, CO.collider_contacts, CO.collider_friction,\n"
        "      CO.collider_restitution, CO.closest_on_triangle)\n"
        "print(sum(len(k.signatures) for k in ks))\n"
    )
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(ROOT / "tests"), env.get("PYTHONPATH", "")])
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "0"


@pytest.mark.parametrize("mesh", ["quad", "box"])
@pytest.mark.parametrize("speed", [0.0, 20.0])
def test_box_rests_on_a_mesh_slab_and_never_passes_through(mesh, speed):
    top = 0.34
    collider = quad(height=top) if mesh == "quad" else slab_box(z1=top)
    box = G.box(3, 3, 2, 0.1, (-0.1, -0.1, top + 0.3))
    s = SolverSettings()
    model = Model.build([box], RIGID, s, ground=Ground(), colliders=[collider])
    assert model.stages()["colliders"]
    state = State.rest(model, velocity=[[0.0, 0.0, -speed]])
    stats = []
    sim = Simulator(model, s)
    lowest = np.inf
    for f in range(36):
        stats.append(sim.step(state, f))
        lowest = min(lowest, float(state.x[:, 2].min()))
    assert lowest > top, "a particle centre passed through the slab"
    assert lowest > top + 0.05 - 0.02
    # at rest on top of the slab (radius 0.05), not on the ground
    assert abs(float(state.x[:, 2].min()) - (top + 0.05)) < 5e-3
    assert float(np.abs(state.v).max()) < 0.05
    assert stats[-1].max_penetration < 5e-3


@pytest.mark.parametrize("mu,sticks", [(0.6, True), (0.15, False)])
def test_box_on_a_tilted_mesh_plane_sticks_above_tan_angle_and_slides_below(mu, sticks):
    angle = np.radians(20.0)  # tan = 0.364
    c, s_ = np.cos(angle), np.sin(angle)
    rot = np.array([[c, 0.0, s_], [0.0, 1.0, 0.0], [-s_, 0.0, c]])  # about y: +z -> (sin, 0, cos)
    normal = rot @ np.array([0.0, 0.0, 1.0])
    collider = quad(half=3.0, rotation=rot, static_friction=mu, dynamic_friction=0.8 * mu)
    box = G.box(3, 3, 2, 0.1, (-0.1, -0.1, 0.0))
    axis_q = np.array([np.cos(angle / 2), 0.0, np.sin(angle / 2), 0.0])
    rest = moved(box, rotation=axis_q)
    rest = moved(rest, -rest.x.mean(0))
    lift = 0.05 - float((rest.x @ normal).min())
    rest = moved(rest, lift * normal)
    mat = Material(stiffness=1.0, static_friction=mu, dynamic_friction=0.8 * mu)
    s = SolverSettings()
    model = Model.build([rest], mat, s, colliders=[collider])
    state = State.rest(model)
    x0 = state.x.mean(0)
    run(model, state, 24)
    slide = float(np.linalg.norm(state.x.mean(0) - x0))
    if sticks:
        assert slide < 2e-3
    else:
        # a = g (sin − μ_k cos) = 2.25 m/s² for 1 s: 1.125 m
        assert abs(slide - 0.5 * 9.81 * (s_ - 0.8 * mu * c)) < 0.03
    assert float((state.x @ normal).min()) > 0.04


def test_soft_body_rests_on_a_mesh_slab():
    box = G.box(3, 3, 2, 0.1, (-0.1, -0.1, 0.6))
    s = SolverSettings()
    model = Model.build([box], Material(stiffness=0.3, damping=0.2), s, colliders=[slab_box()])
    state = State.rest(model)
    run(model, state, 36)
    assert float(state.x[:, 2].min()) > 0.34
    assert abs(float(state.x[:, 2].min()) - 0.39) < 0.02


def test_colliders_are_deterministic():
    out = []
    for _ in range(2):
        box = G.jittered(G.box(3, 3, 2, 0.1, (-0.1, -0.1, 0.5)), seed=1)
        model = Model.build([box], Material(stiffness=0.5), colliders=[slab_box()])
        state = State.rest(model, velocity=[[0.3, 0.1, -2.0]])
        run(model, state, 8)
        out.append(state)
    assert np.array_equal(out[0].x, out[1].x) and np.array_equal(out[0].v, out[1].v)


def test_scene_with_a_collider_bakes(tmp_path):
    """A [[collider]] shelf (ColliderSpec built in code) above the ground holds a dropped ball."""
    import trimesh

    from opd_core.bake import bake
    from opd_core.generator import GeneratorSettings
    from opd_core.pc2 import read_pc2
    from opd_core.scene import BodySpec, ColliderSpec, Scene, compose_matrix, transform_points

    m = trimesh.creation.icosphere(subdivisions=1, radius=0.1)
    ball = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
    matrix = compose_matrix((0.0, 0.0, 0.55), np.eye(3), (1.0, 1.0, 1.0))
    body = BodySpec("ball", *ball, matrix_world=matrix, material=Material(stiffness=1.0),
                    generator=GeneratorSettings(num_candidate_centers=10))
    v = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]])
    shelf_matrix = compose_matrix((0.0, 0.0, 0.3), np.eye(3), (1.0, 1.0, 1.0))
    shelf = ColliderSpec("shelf", v, np.array([[0, 1, 2], [0, 2, 3]]), matrix_world=shelf_matrix,
                         static_friction=0.7, dynamic_friction=0.6)
    scene = Scene(SolverSettings(substeps=6), (body,), ground=Ground(), colliders=(shelf,),
                  frame_end=24)
    result = bake(scene, tmp_path)
    assert result.guard is None
    pos = read_pc2(result.pc2_paths["ball"]).positions.astype(np.float64)
    world = [transform_points(matrix, p) for p in pos]
    assert world[0][:, 2].min() > 0.4
    lowest = min(float(w[:, 2].min()) for w in world)
    assert lowest > 0.28, "the ball fell through the shelf"
    assert abs(float(world[-1][:, 2].min()) - 0.3) < 0.03  # resting on it, not on the ground
