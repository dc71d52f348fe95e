"""Goals that follow an animation, pins on an animated body and inherited motion (issue 17):
the animation file, the particle tracks, the goal springs against a numpy reference, and bakes
of keyframed and deforming bodies."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

import solver_graphs as G
from opd_core.animation import Animation
from opd_core.bake import bake
from opd_core.errors import OPDError
from opd_core.generator import GeneratorSettings
from opd_core.pc2 import read_pc2
from opd_core.scene import BodySpec, Scene
from opd_core.solver import Goal, Material, Model, SolverSettings, State, Simulator
from opd_core.tracks import ParticleTrack, start_motion

FPS = 24.0


def turn_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def keyframed(frames, position, angle=lambda f: 0.0) -> Animation:
    """A matrix_world animation: location ``position(f)``, turned by ``angle(f)`` about z."""
    frames = np.asarray(frames, dtype=np.float64)
    mats = np.tile(np.eye(4), (frames.size, 1, 1))
    for i, f in enumerate(frames):
        mats[i, :3, :3] = turn_z(angle(f))
        mats[i, :3, 3] = position(f)
    return Animation(frames, matrix_world=mats)


def ball_mesh(radius=0.1):
    m = trimesh.creation.icosphere(subdivisions=2, radius=radius)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def world_frames(result, name, animation, frames):
    """The baked PC2 of ``name`` in world space: each frame through its own matrix."""
    pos = read_pc2(result.pc2_paths[name]).positions.astype(np.float64)
    return [p @ animation.matrix(f)[:3, :3].T + animation.matrix(f)[:3, 3]
            for p, f in zip(pos, frames)]


# --------------------------------------------------------------------------- the file
def test_animation_rows_interpolate_and_round_trip(tmp_path):
    anim = keyframed([1, 3, 4], lambda f: (f, 2.0 * f, 0.0), lambda f: 0.1 * f)
    local = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    # exact at a row, linear (in the points) between, the ends hold outside
    np.testing.assert_allclose(anim.points(3, local)[0], [3.0, 6.0, 0.0])
    mid = anim.points(2, local)
    np.testing.assert_allclose(mid, 0.5 * (anim.points(1, local) + anim.points(3, local)))
    np.testing.assert_allclose(anim.points(-5, local), anim.points(1, local))
    np.testing.assert_allclose(anim.points(99, local), anim.points(4, local))
    back = Animation.load(anim.save(tmp_path / "a.npz"))
    np.testing.assert_array_equal(back.matrix_world, anim.matrix_world)
    verts = Animation([1, 2], vertices=np.zeros((2, 5, 3)))
    assert Animation.load(verts.save(tmp_path / "v.npz")).vertex_count == 5
    assert anim.velocity_frames(1.0) == (1.0, 2.0) and anim.velocity_frames(3.0) == (2.0, 3.0)


@pytest.mark.parametrize("make, match", [
    (lambda: Animation([1, 1], matrix_world=np.tile(np.eye(4), (2, 1, 1))), "increasing"),
    (lambda: Animation([1, 2], matrix_world=np.eye(4)), r"\(2, 4, 4\)"),
    (lambda: Animation([1, 2]), "either"),
    (lambda: Animation([1, 2], matrix_world=np.zeros((2, 4, 4))), "singular"),
    (lambda: Animation([1, 2], vertices=np.zeros((3, 4, 3))), r"\(2, V, 3\)"),
])
def test_bad_animations_are_named(make, match):
    with pytest.raises(OPDError, match=match):
        make()


def test_animation_file_errors(tmp_path):
    with pytest.raises(OPDError, match="does not exist"):
        Animation.load(tmp_path / "none.npz")
    np.savez(tmp_path / "extra.npz", frames=np.arange(2.0), matrix_world=np.tile(np.eye(4), (2, 1, 1)),
             speed=np.zeros(2))
    with pytest.raises(OPDError, match="unknown arrays"):
        Animation.load(tmp_path / "extra.npz")
    np.savez(tmp_path / "obj.npz", frames=np.array([object()], dtype=object))
    with pytest.raises(OPDError, match="readable"):
        Animation.load(tmp_path / "obj.npz")  # no pickle


# --------------------------------------------------------------------------- tracks
def test_vertex_track_is_exact_for_affine_motion_and_at_the_start():
    """Each particle follows the best affine map of its neighbourhood: any affine motion of
    vertices that span three dimensions around it moves the particles exactly as it moves
    points, and the start is the rest."""
    rng = np.random.default_rng(0)
    verts = rng.uniform(-0.3, 0.3, size=(200, 3))
    particles = rng.uniform(-0.2, 0.2, size=(40, 3))
    a = np.array([[1.1, 0.2, 0.0], [-0.1, 0.9, 0.3], [0.0, 0.1, 1.2]])
    t = np.array([0.5, -1.0, 2.0])
    rows = np.stack([verts, verts @ a.T + t])
    track = ParticleTrack(Animation([5, 6], vertices=rows), particles, np.full(40, 0.05), verts, 5, FPS)
    np.testing.assert_array_equal(track.at_frame(5), particles)
    np.testing.assert_allclose(track.at_frame(6), particles @ a.T + t, atol=1e-12)
    np.testing.assert_allclose(track(0.5 / FPS), 0.5 * (track.at_frame(5) + track.at_frame(6)))


def test_vertex_track_turns_flat_neighbourhoods_rigidly():
    """Particles under the flat faces of a box (their nearest vertices lie in one plane) turn
    with the mesh: a rigid turn of the mesh moves them rigidly."""
    verts, _ = bar_mesh()
    particles = np.random.default_rng(2).uniform([-0.25, -0.04, -0.04], [0.25, 0.04, 0.04], size=(30, 3))
    rot = turn_z(0.7) @ np.array([[1.0, 0.0, 0.0], [0.0, np.cos(0.4), -np.sin(0.4)],
                                  [0.0, np.sin(0.4), np.cos(0.4)]])
    rows = np.stack([verts, verts @ rot.T + [0.1, 0.2, 0.3]])
    track = ParticleTrack(Animation([1, 2], vertices=rows), particles, np.full(30, 0.03), verts, 1, FPS)
    np.testing.assert_allclose(track.at_frame(2), particles @ rot.T + [0.1, 0.2, 0.3], atol=1e-12)


def test_start_motion_is_the_rigid_motion_arriving_at_the_start():
    x = np.random.default_rng(1).normal(size=(30, 3))
    omega = np.array([0.0, 0.0, 2.4])  # 0.1 rad per frame
    anim = keyframed(np.arange(1, 11), lambda f: (3.0 * f / FPS, 0.0, 0.0), lambda f: 0.1 * f)
    m0 = anim.matrix(10)
    local = (x - m0[:3, 3]) @ m0[:3, :3]  # the particles at frame 10 are x
    track = ParticleTrack(anim, x, np.ones(30), None, 10, FPS)
    v, w = start_motion(track, np.ones(30))
    assert abs(w[2] - omega[2]) < 0.002 * omega[2] and np.abs(w[:2]).max() < 1e-9
    # the mass centre's velocity: the chord from frame 9 over one frame
    c9 = (local @ anim.matrix(9)[:3, :3].T + anim.matrix(9)[:3, 3]).mean(0)
    np.testing.assert_allclose(v, (x.mean(0) - c9) * FPS, atol=1e-9)


# --------------------------------------------------------------------------- solver
def test_goal_springs_match_the_xpbd_formula():
    """One substep of one iteration on a free box (no gravity): p = x + h v, then
    Δλ = (g − p − βλ)/(1 + β) from λ = 0, with β = compliance_ratio(w s)."""
    from opd_core.solver.settings import compliance_ratio, goal_reference_step

    box = G.jittered(G.box(2, 2, 2, 0.1), seed=5)
    settings = SolverSettings(fps=FPS, substeps=1, iterations=1, gravity=(0.0, 0.0, 0.0))
    goal_at = box.x + [0.02, -0.01, 0.03]
    weights = np.linspace(0.1, 1.0, box.particle_count)
    model = Model.build([box], [Material(stiffness=0.0, damping=0.0)], settings,
                        goals={0: Goal(weights, lambda t: goal_at, stiffness=0.8)})
    sim = Simulator(model, settings)
    assert "goals(8 pulled, 0 damped)" in sim.stage_names()
    state = State.rest(model, velocity=[[0.3, 0.0, 0.0]])
    x0, v0 = state.x.copy(), state.v.copy()
    sim.step(state)
    h = 1.0 / FPS
    step = goal_reference_step(model.body_length[0])
    beta = np.array([compliance_ratio(w * 0.8, h, step) for w in weights])
    p = x0 + h * v0
    want = p + (goal_at - p) / (1.0 + beta)[:, None]
    np.testing.assert_allclose(state.x, want, atol=1e-14)


def test_goals_off_cost_nothing():
    box = G.box(2, 2, 2, 0.1)
    settings = SolverSettings()
    still = Model.build([box], [Material()], settings)
    zero = Model.build([box], [Material()], settings, goals={0: Goal(0.0, lambda t: box.x)})
    for model in (still, zero):
        assert not model.stages()["goals"]
        assert not any(name.startswith("goals") for name in Simulator(model, settings).stage_names())


def test_bad_goals_are_named():
    box = G.box(2, 2, 2, 0.1)
    with pytest.raises(OPDError, match="0..1"):
        Model.build([box], goals={0: Goal(np.full(8, 1.5), lambda t: box.x)})
    with pytest.raises(OPDError, match="goal_stiffness"):
        Model.build([box], goals={0: Goal(1.0, lambda t: box.x, stiffness=2.0)})
    with pytest.raises(OPDError, match="object index"):
        Model.build([box], goals={3: Goal(1.0, lambda t: box.x)})


# --------------------------------------------------------------------------- bakes
def test_weight_one_stiffness_one_follows_the_animation(tmp_path):
    """A keyframed soft ball that turns and travels: the baked mesh is the animation's at
    every frame, within 0.1 % of its size (through each frame's own matrix)."""
    verts, faces = ball_mesh()
    frames = np.arange(1, 25, dtype=np.float64)
    anim = keyframed(frames, lambda f: (0.05 * f, 0.0, 0.5 + 0.02 * np.sin(f)), lambda f: 0.15 * f)
    body = BodySpec("ball", verts, faces, animation=anim, goal_weights=1.0, goal_stiffness=1.0,
                    material=Material(stiffness=0.2), generator=GeneratorSettings(num_candidate_centers=40))
    scene = Scene(SolverSettings(substeps=4), (body,), frame_start=1, frame_end=24)
    result = bake(scene, tmp_path)
    size = np.ptp(verts, axis=0).max()
    for world, f in zip(world_frames(result, "ball", anim, frames), frames):
        want = anim.points(f, verts)
        assert np.abs(world - want).max() < 1e-3 * size, f


def test_partial_goal_lags_overshoots_and_settles(tmp_path):
    """Weight 0.3 on a ball at rest that the animation moves 0.5 m in 0.25 s and stops: it
    trails the animation while it moves, swings past it after the stop and comes back onto it
    within 2 %. (Inheriting the animation's velocity it would start moving with it.)"""
    verts, faces = ball_mesh()
    frames = np.arange(1, 13, dtype=np.float64)
    anim = keyframed(frames, lambda f: (min(f - 1.0, 6.0) / 12.0, 0.0, 0.5))
    body = BodySpec("ball", verts, faces, animation=anim, goal_weights=0.3, goal_stiffness=0.3,
                    goal_damping=0.2, material=Material(stiffness=0.2), inherit_velocity=False,
                    generator=GeneratorSettings(num_candidate_centers=40))
    scene = Scene(SolverSettings(substeps=4, gravity=(0.0, 0.0, 0.0)), (body,), frame_start=1, frame_end=72)
    result = bake(scene, tmp_path)
    world = world_frames(result, "ball", anim, np.arange(1, 73))
    centre = np.array([w.mean(axis=0)[0] for w in world])
    want = np.array([min(f - 1.0, 6.0) / 12.0 for f in range(1, 73)])
    offset = centre - want
    size = np.ptp(verts, axis=0).max()
    assert offset[2:7].max() < -0.01 * size          # lags while moving (+x)
    assert offset[7:30].max() > 0.01 * size          # overshoots after the stop
    assert np.abs(offset[-10:]).max() < 0.02 * size  # settles


def test_pins_follow_the_animation(tmp_path):
    verts, faces = ball_mesh()
    frames = np.arange(1, 13, dtype=np.float64)
    anim = keyframed(frames, lambda f: (0.0, 0.04 * f, 0.5))
    top = np.flatnonzero(verts[:, 2] > 0.08)
    body = BodySpec("ball", verts, faces, animation=anim, pin_vertices=top,
                    material=Material(stiffness=0.2), generator=GeneratorSettings(num_candidate_centers=40))
    scene = Scene(SolverSettings(substeps=2), (body,), frame_start=1, frame_end=12)
    result = bake(scene, tmp_path)
    x = np.load(result.particles_npz, allow_pickle=False)["x"]
    moved = x[-1] - x[0]
    # the pinned particles (the top ones) moved with the animation, 0.04 m per frame along y
    pinned = np.flatnonzero(np.abs(moved - [0.0, 0.04 * 11, 0.0]).max(axis=1) < 1e-9)
    assert pinned.size >= 1 and np.all(x[0][pinned, 2] > 0.5 + 0.03)
    assert np.median(moved[:, 1]) > 0.3  # and pulled the body along


@pytest.mark.parametrize("inherit", [True, False])
def test_inherited_velocity(tmp_path, inherit):
    """Keyframed at 3 m/s up to the start frame, gravity off: 3 m/s after it (plus the
    initial velocity) — or only the initial velocity without inheriting."""
    verts, faces = ball_mesh()
    anim = keyframed(np.arange(1, 11), lambda f: (3.0 * f / FPS, 0.0, 0.5))
    body = BodySpec("ball", verts, faces, animation=anim, inherit_velocity=inherit, velocity=(0.0, 0.0, 1.0),
                    material=Material(stiffness=1.0), generator=GeneratorSettings(num_candidate_centers=40))
    scene = Scene(SolverSettings(substeps=2, gravity=(0.0, 0.0, 0.0)), (body,), frame_start=10, frame_end=16)
    result = bake(scene, tmp_path)
    x = np.load(result.particles_npz, allow_pickle=False)["x"]
    v = (x[1:].mean(axis=1) - x[:-1].mean(axis=1)) * FPS
    want = [3.0 if inherit else 0.0, 0.0, 1.0]
    np.testing.assert_allclose(v, np.tile(want, (v.shape[0], 1)), atol=1e-9)


def bar_mesh():
    m = trimesh.creation.box(extents=(0.6, 0.1, 0.1)).subdivide().subdivide().subdivide()
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def bend(v, angle):
    """The bar bent about z: the cross-section at x turns by angle · (x + 0.3)/0.6."""
    if abs(angle) < 1e-9:
        return v.copy()
    r = 0.6 / angle
    ang = angle * (v[:, 0] + 0.3) / 0.6
    out = v.copy()
    out[:, 0] = -0.3 + (r - v[:, 1]) * np.sin(ang)
    out[:, 1] = r - (r - v[:, 1]) * np.cos(ang)
    return out


def test_deforming_body_follows_its_vertex_animation(tmp_path):
    """A bar bent by 1.2 rad and back (world vertices per frame, as an armature gives them),
    weight 1 and goal stiffness 1: the baked mesh is the animation's within 1.5 % of its
    length at every frame (the rest is skinning: the particles' own turn comes from the shape
    matching), and the particles are on their tracks."""
    verts, faces = bar_mesh()
    frames = np.arange(1, 25, dtype=np.float64)
    rows = np.stack([bend(verts, 1.2 * np.sin(np.pi * (f - 1) / 23)) for f in frames])
    anim = Animation(frames, vertices=rows)
    body = BodySpec("bar", verts, faces, animation=anim, goal_weights=1.0, goal_stiffness=1.0,
                    material=Material(stiffness=0.3), generator=GeneratorSettings(num_candidate_centers=60))
    scene = Scene(SolverSettings(substeps=4, gravity=(0.0, 0.0, 0.0)), (body,), frame_start=1, frame_end=24)
    result = bake(scene, tmp_path)
    pos = read_pc2(result.pc2_paths["bar"]).positions.astype(np.float64)
    err = np.abs(pos - rows).max(axis=(1, 2)) / 0.6
    assert err.max() < 0.015, err
    x = np.load(result.particles_npz, allow_pickle=False)["x"]
    # (the track rebuilt with one nominal radius for the neighbour weights: close, not equal)
    track = ParticleTrack(anim, x[0], np.full(x.shape[1], 0.05), verts, 1, FPS)
    for f in (6, 12, 24):
        assert np.abs(x[f - 1] - track.at_frame(f)).max() < 1e-3 * 0.6


# --------------------------------------------------------------------------- scene files
def write_scene(tmp_path, body_lines: str) -> "Path":
    from pathlib import Path

    verts, faces = ball_mesh()
    trimesh.Trimesh(verts, faces, process=False).export(tmp_path / "ball.ply")
    path = Path(tmp_path) / "scene.toml"
    path.write_text(f"""[solver]\nframes = 4\nsubsteps = 2\n\n[[body]]\nmesh = "ball.ply"\n{body_lines}\n""")
    return path


def test_scene_file_animation_and_goal_keys(tmp_path):
    verts, _ = ball_mesh()
    keyframed(np.arange(1, 5), lambda f: (0.1 * f, 0.0, 0.5)).save(tmp_path / "move.npz")
    np.save(tmp_path / "w.npy", np.linspace(0.0, 1.0, verts.shape[0]))
    scene = Scene.load(write_scene(tmp_path, 'animation = "move.npz"\ngoal_weights = "w.npy"\n'
                                             'goal_stiffness = 0.7\ngoal_damping = 0.2\ninherit_velocity = false'))
    body = scene.bodies[0]
    assert body.animation.matrix_world.shape == (4, 4, 4) and body.uses_goals
    assert body.goal_weights.shape == (verts.shape[0],) and body.goal_stiffness == 0.7
    assert body.goal_damping == 0.2 and body.inherit_velocity is False
    assert scene.fingerprint() != Scene.load(write_scene(tmp_path, 'animation = "move.npz"')).fingerprint()


@pytest.mark.parametrize("lines, match", [
    ('animation = "none.npz"', "does not exist"),
    ('animation = 3', "path of an .npz"),
    ('animation = "move.npz"\nlocation = [0, 0, 1]', "remove location"),
    ('goal_weights = 0.5', "need an animation"),
    ('animation = "move.npz"\ngoal_weights = 1.5', "0..1"),
    ('animation = "move.npz"\ngoal_weights = "short.npy"', "one weight per vertex"),
    ('animation = "move.npz"\ngoal_stiffness = -1', "goal_stiffness"),
    ('animation = "move.npz"\ninherit_velocity = 1', "true or false"),
    ('animation = "verts.npz"', "vertices but the mesh has"),
])
def test_scene_file_animation_errors_name_the_key(tmp_path, lines, match):
    keyframed(np.arange(1, 5), lambda f: (0.1 * f, 0.0, 0.5)).save(tmp_path / "move.npz")
    Animation([1, 2], vertices=np.zeros((2, 7, 3))).save(tmp_path / "verts.npz")
    np.save(tmp_path / "short.npy", np.zeros(3))
    with pytest.raises(OPDError, match=match):
        Scene.load(write_scene(tmp_path, lines))


def test_a_goal_looks_the_same_at_any_substeps(tmp_path):
    """The partial goal's swing (lag and overshoot of the centre behind the animation) at 4,
    8 and 16 substeps: the curves agree within 10 % of the swing, and closer the finer."""
    verts, faces = ball_mesh()
    frames = np.arange(1, 13, dtype=np.float64)
    anim = keyframed(frames, lambda f: (min(f - 1.0, 6.0) / 12.0, 0.0, 0.5))
    curves = []
    for substeps in (4, 8, 16):
        body = BodySpec("ball", verts, faces, animation=anim, goal_weights=0.3, goal_stiffness=0.3,
                        goal_damping=0.2, material=Material(stiffness=0.2), inherit_velocity=False,
                        generator=GeneratorSettings(num_candidate_centers=40))
        scene = Scene(SolverSettings(substeps=substeps, gravity=(0.0, 0.0, 0.0)), (body,),
                      frame_start=1, frame_end=36)
        result = bake(scene, tmp_path / str(substeps))
        x = np.load(result.particles_npz, allow_pickle=False)["x"].mean(axis=1)[:, 0]
        curves.append(x - np.array([min(f - 1.0, 6.0) / 12.0 for f in range(1, 37)]))
    swing = np.abs(curves[2]).max()
    d48, d816 = np.abs(curves[0] - curves[1]).max(), np.abs(curves[1] - curves[2]).max()
    assert swing > 0.02  # it does swing (the centre lags by cm)
    assert d816 < d48 and d816 < 0.1 * swing, (d48, d816, swing)
