"""Keyframed and deforming colliders (issue 17): a fast paddle pushes a resting ball without
passing through it, a platform carries a box, a turntable turns one, a deforming sheet lifts
one; still colliders do not pay for any of it."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from opd_core.animation import Animation
from opd_core.bake import bake
from opd_core.generator import GeneratorSettings
from opd_core.pc2 import read_pc2
from opd_core.scene import BodySpec, ColliderSpec, Scene
from opd_core.solver import Collider, Ground, Material, Model, SolverSettings, Simulator
from opd_core.solver.colliders import is_closed

FPS = 24.0


def translations(frames, position) -> Animation:
    frames = np.asarray(frames, dtype=np.float64)
    mats = np.tile(np.eye(4), (frames.size, 1, 1))
    for i, f in enumerate(frames):
        mats[i, :3, 3] = position(f)
    return Animation(frames, matrix_world=mats)


def mesh(m, offset=(0.0, 0.0, 0.0)):
    return np.asarray(m.vertices, dtype=np.float64) + offset, np.asarray(m.faces, dtype=np.int64)


def ball(radius=0.1, z=0.1):
    return mesh(trimesh.creation.icosphere(subdivisions=2, radius=radius), (0.0, 0.0, z))


@pytest.mark.parametrize("shape", ["cube", "sheet"])
def test_a_fast_paddle_pushes_a_resting_ball_and_never_passes_through(tmp_path, shape):
    """A collider moving at 10 m/s into a soft ball resting on the ground, default substeps: the
    ball is thrown ahead of it and no vertex of it is ever inside the cube (or behind the single
    sheet) by more than 1 % of the ball's size."""
    bv, bf = ball()
    if shape == "cube":
        cv, cf = mesh(trimesh.creation.box(extents=(0.2, 0.4, 0.4)), (0.0, 0.0, 0.2))
        front = 0.1
    else:
        cv = np.array([[0.0, -0.3, 0.0], [0.0, 0.3, 0.0], [0.0, 0.3, 0.4], [0.0, -0.3, 0.4]])
        cf = np.array([[0, 1, 2], [0, 2, 3]])
        front = 0.0
    x_at = lambda f: -0.5 + 10.0 * (min(f, 4.0) - 1.0) / FPS  # noqa: E731  10 m/s, stops at frame 4
    anim = translations(np.arange(1, 25), lambda f: (x_at(f), 0.0, 0.0))
    body = BodySpec("ball", bv, bf, material=Material(stiffness=0.3),
                    generator=GeneratorSettings(num_candidate_centers=60))
    collider = ColliderSpec("paddle", cv, cf, animation=anim)
    scene = Scene(SolverSettings(), (body,), ground=Ground(), colliders=(collider,), frame_start=1, frame_end=10)
    result = bake(scene, tmp_path)
    pos = read_pc2(result.pc2_paths["ball"]).positions.astype(np.float64)
    size = 0.2
    for frame, p in enumerate(pos, start=1):
        face = x_at(frame) + front
        if shape == "cube":
            inside = (p[:, 0] < face) & (p[:, 0] > face - 0.2) & (np.abs(p[:, 1]) < 0.2) & (p[:, 2] < 0.4)
            depth = float((face - p[inside, 0]).max()) if inside.any() else 0.0
        else:
            depth = float((face - p[:, 0]).max())  # the ball started in front of the sheet
        assert depth <= 0.01 * size, (frame, depth / size)
    x = np.load(result.particles_npz, allow_pickle=False)["x"]
    speed = (x[-1, :, 0].mean() - x[-2, :, 0].mean()) * FPS
    assert speed > 5.0  # thrown: the paddle moved at 10 m/s
    assert "moving" in " ".join(result_stage_names(scene))


def result_stage_names(scene):
    from opd_core.bake.prepare import prepare

    prepared = prepare(scene)
    return Simulator(prepared.model, scene.solver).stage_names()


@pytest.mark.parametrize("stiffness", [1.0, 0.5])
def test_a_box_rides_a_keyframed_platform(tmp_path, stiffness):
    """A platform rests for half a second, slides 1 m in 1 s and stops; friction 0.8: a box on
    it (rigid or soft) travels with it, within 5 % of its travel at the end."""
    bv, bf = mesh(trimesh.creation.box(extents=(0.2, 0.2, 0.2)), (0.0, 0.0, 0.15))
    pv, pf = mesh(trimesh.creation.box(extents=(2.0, 1.0, 0.1)))
    anim = translations(np.arange(1, 50), lambda f: (np.clip((f - 12.0) / FPS, 0.0, 1.0), 0.0, 0.0))
    body = BodySpec("box", bv, bf, material=Material(stiffness=stiffness, static_friction=0.8,
                                                     dynamic_friction=0.8),
                    generator=GeneratorSettings(num_candidate_centers=30))
    platform = ColliderSpec("platform", pv, pf, animation=anim, static_friction=0.8, dynamic_friction=0.8)
    scene = Scene(SolverSettings(), (body,), colliders=(platform,), frame_start=1, frame_end=60)
    result = bake(scene, tmp_path)
    x = np.load(result.particles_npz, allow_pickle=False)["x"]
    travel = x[-1].mean(axis=0) - x[0].mean(axis=0)
    assert abs(travel[0] - 1.0) < 0.05 and abs(travel[1]) < 0.05
    assert x[-1][:, 2].min() > 0.05 - 0.01  # still on the platform's top (z = 0.05)


def test_a_turntable_turns_what_lies_on_it(tmp_path):
    """A disc turning at 1 rad/s about z for 2 s: a box 0.5 m from the axis (centripetal
    0.5 m/s² < μg) turns with it by 2 rad, within 5 %, and stays 0.5 m out."""
    disc = trimesh.creation.cylinder(radius=1.0, height=0.1, sections=48)
    dv, df = mesh(disc)
    frames = np.arange(1, 50, dtype=np.float64)
    mats = np.tile(np.eye(4), (frames.size, 1, 1))
    for i, f in enumerate(frames):
        a = (f - 1.0) / FPS
        mats[i, :2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    bv, bf = mesh(trimesh.creation.box(extents=(0.15, 0.15, 0.15)), (0.5, 0.0, 0.05 + 0.075))
    body = BodySpec("box", bv, bf, material=Material(stiffness=1.0, static_friction=0.8, dynamic_friction=0.8),
                    generator=GeneratorSettings(num_candidate_centers=30))
    table = ColliderSpec("turntable", dv, df, animation=Animation(frames, matrix_world=mats),
                         static_friction=0.8, dynamic_friction=0.8)
    scene = Scene(SolverSettings(), (body,), colliders=(table,), frame_start=1, frame_end=49)
    result = bake(scene, tmp_path)
    c = np.load(result.particles_npz, allow_pickle=False)["x"].mean(axis=1)
    angle = np.unwrap(np.arctan2(c[:, 1], c[:, 0]))
    assert abs(angle[-1] - 2.0) < 0.05 * 2.0, angle[-1]
    assert abs(np.hypot(c[-1, 0], c[-1, 1]) - 0.5) < 0.03


def test_a_deforming_sheet_lifts_a_ball(tmp_path):
    """A vertex-animated sheet (every triangle moving on its own, as an armature or a shape key
    moves them) rising 0.3 m in 1 s under a resting ball: the ball rides up on it."""
    n = 9
    g = np.linspace(-1.0, 1.0, n)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    sv = np.stack([gx.ravel(), gy.ravel(), np.zeros(n * n)], axis=1)
    quads = [(i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1)
             for i in range(n - 1) for j in range(n - 1)]
    sf = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    frames = np.arange(1, 37, dtype=np.float64)
    # a bump: the middle rises most
    rise = lambda f: 0.3 * np.clip((f - 1.0) / FPS, 0.0, 1.0)  # noqa: E731
    rows = np.stack([sv + np.outer(rise(f) * (1.2 - 0.2 * np.hypot(sv[:, 0], sv[:, 1])), [0, 0, 1.0])
                     for f in frames])
    bv, bf = ball(0.1, 0.1 * 1.2 * 0 + 0.1)
    body = BodySpec("ball", bv, bf, material=Material(stiffness=0.3),
                    generator=GeneratorSettings(num_candidate_centers=40))
    sheet = ColliderSpec("sheet", sv, sf, animation=Animation(frames, vertices=rows))
    scene = Scene(SolverSettings(), (body,), colliders=(sheet,), frame_start=1, frame_end=36)
    result = bake(scene, tmp_path)
    x = np.load(result.particles_npz, allow_pickle=False)["x"]
    assert x[-1][:, 2].mean() - x[0][:, 2].mean() > 0.3  # carried up (the middle rose 0.36 m)
    assert x[:, :, 2].min() > -0.05  # never fell through


def test_still_colliders_do_not_run_the_moving_code():
    box = trimesh.creation.box(extents=(1.0, 1.0, 0.1))
    v, f = mesh(box)
    from solver_graphs import box as lattice

    g = lattice(2, 2, 2, 0.1, (0.0, 0.0, 0.2))
    still = Model.build([g], colliders=[Collider(v, f)])
    moving = Model.build([g], colliders=[Collider(v, f, motion=lambda t: v + [0.0, 0.0, t])])
    assert not still.uses_moving_colliders and moving.uses_moving_colliders
    names = " ".join(Simulator(still).stage_names())
    assert "colliders" in names and "moving" not in names
    assert "moving" in " ".join(Simulator(moving).stage_names())
    assert is_closed(f) and not is_closed(f[:4])
