"""Force fields (issue 18): wind and point forces with their drag, against closed forms.

A body in a steady wind reaches the terminal velocity (s d + g)/k of its drag k at any substeps;
the falloff laws are Blender's (a numpy mirror of ``effector_falloff``); a point force pushes or
pulls along the line to its point; the noise is deterministic and bounded; bad ``[[force]]``
tables name the key; a resumed bake with wind equals an uninterrupted one.
"""

from __future__ import annotations

import math
from pathlib import Path

import numba
import numpy as np
import pytest
import trimesh

import solver_graphs as G
from opd_core.bake import bake
from opd_core.bake.outputs import PARTICLES_NPZ, load_particles
from opd_core.errors import BakeCancelled, InputError
from opd_core.scene import Scene, scene_from_dict
from opd_core.solver import ForceField, Material, Model, Simulator, SolverSettings, State
from opd_core.solver import forces as F
from opd_core.solver.force_fields import pack_force_fields

FPS = 24.0
GRAVITY = np.array([0.0, 0.0, -9.81])


def _run(graph, material, forces, substeps, frames, gravity=tuple(GRAVITY)):
    s = SolverSettings(substeps=substeps, fps=FPS, gravity=gravity)
    model = Model.build([graph], [material], s, forces=forces)
    sim = Simulator(model, s)
    state = State.rest(model)
    velocities = []
    for f in range(frames):
        sim.step(state, f)
        velocities.append(np.average(state.v, axis=0, weights=model.graphs[0].m))
    return sim, state, np.array(velocities)


def _terminal(strength, direction, drag, gravity=GRAVITY):
    d = np.asarray(direction, dtype=np.float64)
    return (strength * d / np.linalg.norm(d) + gravity) / drag


# --------------------------------------------------------------------------- terminal speed
WIND = dict(kind="wind", strength=3.0, direction=(1.0, 0.0, 0.5), drag=2.0)


@pytest.mark.parametrize("material", [Material(stiffness=1.0), Material(stiffness=0.4)],
                         ids=["rigid", "soft"])
def test_a_body_in_steady_wind_reaches_its_terminal_speed(material):
    """v(t) = v_t (1 − e^(−k t)) with v_t = (s d + g)/k, the same at 2 and 8 substeps: the
    speed after 3 s (6 drag times) is within 5 % of v_t (it is within 0.3 %, e^(−6)), and
    the whole curve is the closed form's to 1e-9 m/s."""
    box = G.box(2, 2, 2, 0.1, (0.0, 0.0, 1.0))
    wind = ForceField(**WIND)
    v_t = _terminal(3.0, WIND["direction"], 2.0)
    t = np.arange(1, 73) / FPS
    want = v_t[None, :] * -np.expm1(-2.0 * t)[:, None]
    curves = []
    for substeps in (2, 8):
        _, _, v = _run(box, material, [wind], substeps, 72)
        assert abs(np.linalg.norm(v[-1]) / np.linalg.norm(v_t) - 1.0) < 0.05
        np.testing.assert_allclose(v, want, atol=1e-9)
        curves.append(v)
    np.testing.assert_allclose(curves[0], curves[1], atol=1e-10)


def test_a_rigid_body_in_uniform_wind_does_not_spin():
    """Every particle of a rigid body feels the same push: no spurious spin."""
    box = G.box(3, 2, 2, 0.1, (0.0, 0.0, 1.0))
    _, state, _ = _run(box, Material(stiffness=1.0), [ForceField(**WIND)], 4, 24)
    assert np.abs(state.omega).max() < 1e-9


def test_drag_without_strength_slows_a_thrown_body_exponentially():
    """strength 0, drag k: v = v₀ e^(−k t) without gravity (the air is still)."""
    box = G.box(2, 2, 2, 0.1, (0.0, 0.0, 1.0))
    s = SolverSettings(substeps=4, fps=FPS, gravity=(0.0, 0.0, 0.0))
    model = Model.build([box], [Material(stiffness=1.0)], s,
                        forces=[ForceField(kind="wind", strength=0.0, direction=(0, 0, 1), drag=1.5)])
    sim, state = Simulator(model, s), State.rest(model)
    state.v[:] = (2.0, -1.0, 0.0)
    for f in range(24):
        sim.step(state, f)
    np.testing.assert_allclose(state.v, np.tile([2.0, -1.0, 0.0], (box.particle_count, 1))
                               * math.exp(-1.5), rtol=1e-9)


# --------------------------------------------------------------------------- falloff, point force
def _falloff_reference(field: ForceField, x: np.ndarray) -> np.ndarray:
    """Blender's effector_falloff in numpy (plane shape for a wind, point shape for a point)."""
    def law(r, power, r_min, r_max):
        out = np.where(r < r_min, 1.0, (1.0 + r - r_min) ** -power if power else 1.0)
        return np.where((r_max > 0) & (r > r_max), 0.0, out)

    rel = x - np.asarray(field.location)
    axis = np.asarray(field.direction)
    along = rel @ axis
    if field.falloff == "sphere":
        r = np.abs(along) if field.kind == "wind" else np.linalg.norm(rel, axis=1)
        return law(r, field.falloff_power, field.min_distance, field.max_distance)
    phi = law(np.abs(along), field.falloff_power, field.min_distance, field.max_distance)
    off = np.linalg.norm(rel - along[:, None] * axis, axis=1)
    radial = off if field.falloff == "tube" else np.degrees(np.arctan2(off, along))
    return phi * law(radial, field.radial_power, field.radial_min, field.radial_max)


def _accelerations(forces, x, gravity=(0.0, 0.0, 0.0), t=0.0):
    """What the kernel gives particles at rest at ``x`` over a tiny substep with no drag."""
    h = 1e-6
    fields, waves = pack_force_fields(forces)
    v = np.tile(np.asarray(gravity) * h, (x.shape[0], 1))  # as the prediction left it
    p = x + h * v
    F.apply_force_fields(x, v, p, np.ones(x.shape[0]), fields, waves, *gravity, h, t)
    return v / h


FIELDS = [
    ForceField(kind="point", strength=2.0, location=(0.5, 0.0, 0.0), falloff_power=2.0),
    ForceField(kind="point", strength=-1.0, location=(0.0, 0.3, 0.0), falloff_power=1.0,
               min_distance=0.4, max_distance=1.5),
    ForceField(kind="wind", strength=1.0, direction=(0, 0, 1), location=(0, 0, -0.5),
               falloff_power=1.5, max_distance=2.0),
    ForceField(kind="wind", strength=1.0, direction=(1, 1, 0), falloff="tube", falloff_power=1.0,
               radial_power=2.0, radial_max=0.8),
    ForceField(kind="point", strength=1.0, location=(0, 0, 0), direction=(0, 0, 1),
               falloff="cone", radial_power=1.0, radial_min=10.0, radial_max=60.0),
]


@pytest.mark.parametrize("field", FIELDS, ids=lambda f: f"{f.kind}-{f.falloff}")
def test_each_falloff_law_is_blenders(field):
    """The kernel's acceleration at 200 points is φ(x) s d(x) of the numpy mirror."""
    x = np.random.default_rng(3).uniform(-1.5, 1.5, (200, 3))
    a = _accelerations([field], x)
    phi = _falloff_reference(field, x)
    if field.kind == "wind":
        d = np.tile(field.direction, (x.shape[0], 1))
    else:
        rel = x - np.asarray(field.location)
        d = rel / np.linalg.norm(rel, axis=1, keepdims=True)
    # fastmath's afn lets LLVM approximate pow to ~5e-7 (opd_core/jit.py)
    np.testing.assert_allclose(a, field.strength * phi[:, None] * d, rtol=2e-6, atol=1e-9)
    assert 0.0 < np.count_nonzero(phi) < x.shape[0] or field.falloff == "sphere"


def test_a_point_force_pushes_and_pulls_with_an_inverse_power_law():
    """Power 2: a particle at distance r feels |a| = s (1 + r)^(−2), away from the point for
    s > 0 and towards it for s < 0, and fields add up."""
    x = np.array([[1.0, 0.0, 0.0], [0.0, 3.0, 0.0], [0.0, 0.0, -0.5]])
    r = np.linalg.norm(x, axis=1)
    push = ForceField(kind="point", strength=4.0, location=(0, 0, 0), falloff_power=2.0)
    pull = ForceField(kind="point", strength=-4.0, location=(0, 0, 0), falloff_power=2.0)
    a_push, a_pull = _accelerations([push], x), _accelerations([pull], x)
    np.testing.assert_allclose(np.einsum("ij,ij->i", a_push, x / r[:, None]), 4.0 / (1 + r) ** 2,
                               rtol=2e-6)
    np.testing.assert_allclose(a_pull, -a_push)
    np.testing.assert_allclose(_accelerations([push, pull], x), 0.0, atol=1e-9)


def test_a_body_released_near_a_pulling_point_falls_towards_it():
    """A rigid box 1 m from an attracting point (no gravity) moves straight towards it, faster
    than a constant pull of its starting strength would take it (the pull grows as it nears)."""
    box = G.box(2, 2, 2, 0.1, (0.95, -0.05, -0.05))
    pull = ForceField(kind="point", strength=-2.0, location=(0.0, 0.0, 0.0), falloff_power=2.0)
    _, state, _ = _run(box, Material(stiffness=1.0), [pull], 4, 12, gravity=(0.0, 0.0, 0.0))
    c0, c1 = box.x.mean(axis=0), state.x.mean(axis=0)
    t = 12 / FPS
    assert abs(c1[1]) < 1e-9 and abs(c1[2]) < 1e-9
    assert c0[0] - c1[0] > 0.5 * 2.0 / (1 + c0[0]) ** 2 * t * t


# --------------------------------------------------------------------------- noise
def test_noise_is_deterministic_bounded_and_varies():
    gust = ForceField(kind="wind", strength=2.0, direction=(1, 0, 0), noise=0.5, noise_scale=0.7,
                      noise_frequency=2.0, seed=7)
    x = np.random.default_rng(0).uniform(-2, 2, (500, 3))
    a = _accelerations([gust], x, t=0.3)
    assert np.all(np.abs(a[:, 0] - 2.0) <= 0.5 + 1e-9) and np.all(a[:, 1:] == 0.0)
    assert a[:, 0].std() > 0.05  # it is noise, not a constant
    np.testing.assert_array_equal(a, _accelerations([gust], x, t=0.3))
    assert not np.array_equal(a, _accelerations([gust], x, t=0.8))  # it changes in time
    other = ForceField(kind="wind", strength=2.0, direction=(1, 0, 0), noise=0.5, noise_scale=0.7,
                       noise_frequency=2.0, seed=8)
    assert not np.array_equal(a, _accelerations([other], x, t=0.3))


def test_noisy_wind_is_bit_identical_across_runs_and_thread_counts():
    box = G.box(3, 3, 2, 0.1, (0.0, 0.0, 1.0))
    gust = ForceField(kind="wind", strength=2.0, direction=(1, 0, 0), noise=1.0, seed=1)
    threads = numba.get_num_threads()
    runs = []
    try:
        for n in (1, min(2, numba.config.NUMBA_NUM_THREADS), 1):
            numba.set_num_threads(n)
            s = SolverSettings(substeps=2, fps=FPS)
            model = Model.build([box], [Material(stiffness=0.4)], s, forces=[gust])
            sim, state = Simulator(model, s), State.rest(model)
            for f in range(6):
                sim._step(state, f)  # the threaded path, whatever the model's size
            runs.append(state.x.copy())
    finally:
        numba.set_num_threads(threads)
    np.testing.assert_array_equal(runs[0], runs[1])
    np.testing.assert_array_equal(runs[0], runs[2])


# --------------------------------------------------------------------------- TOML
def _scene_with(tmp_path: Path, force_toml: str) -> str:
    mesh = trimesh.creation.icosphere(subdivisions=1, radius=0.1)
    mesh.export(tmp_path / "ball.obj")
    text = f"""
[solver]
fps = 24
frames = 12
substeps = 4
[[body]]
mesh = "ball.obj"
location = [0, 0, 1]
stiffness = 0.5
[body.generator]
num_candidate_centers = 40
{force_toml}
"""
    (tmp_path / "scene.toml").write_text(text)
    return str(tmp_path / "scene.toml")


@pytest.mark.parametrize("table, key, words", [
    ('kind = "breeze"\nstrength = 1.0\ndirection = [1, 0, 0]', "kind", ["'breeze'", "'wind'"]),
    ('strength = 1.0\ndirection = [1, 0, 0]', "kind", ["missing"]),
    ('kind = "wind"\nstrength = 1.0', "direction", ["needs a direction"]),
    ('kind = "point"\nstrength = 1.0', "location", ["needs a location"]),
    ('kind = "wind"\ndirection = [1, 0, 0]\ndrag = -1.0', "drag", ["-1.0", ">= 0"]),
    ('kind = "wind"\ndirection = [0, 0, 0]', "direction", ["no length"]),
    ('kind = "wind"\ndirection = [1, 0]', "direction", ["3 numbers"]),
    ('kind = "wind"\ndirection = [1, 0, 0]\nfalloff = "cube"', "falloff", ["'cube'", "'tube'"]),
    ('kind = "wind"\ndirection = [1, 0, 0]\nstrength = "strong"', "strength", ["'strong'", "number"]),
    ('kind = "wind"\ndirection = [1, 0, 0]\nnoise_scale = 0.0', "noise_scale", ["> 0"]),
    ('kind = "point"\nlocation = [0, 0, 0]\nmin_distance = 2.0\nmax_distance = 1.0',
     "min_distance", ["max_distance"]),
    ('kind = "wind"\ndirection = [1, 0, 0]\nstrenght = 1.0', "strenght", ["did you mean 'strength'"]),
])
def test_a_bad_force_table_names_the_key(tmp_path, table, key, words):
    path = _scene_with(tmp_path, "[[force]]\n" + table)
    with pytest.raises(InputError) as err:
        Scene.load(path)
    message = str(err.value)
    assert "[force 1]" in message and key in message, message
    for w in words:
        assert w in message, message


def test_forces_from_toml_and_the_fingerprint(tmp_path):
    path = _scene_with(tmp_path, '[[force]]\nkind = "wind"\nstrength = 2\ndirection = [0, 2, 0]\n'
                                 '[[force]]\nkind = "point"\nlocation = [0, 0, 0]\nstrength = -1\n'
                                 'falloff_power = 2\nname = "sink"')
    scene = Scene.load(path)
    wind, sink = scene.forces
    assert wind.direction == (0.0, 1.0, 0.0) and wind.drag == 1.0 and sink.drag == 0.0
    assert sink.name == "sink" and sink.falloff_power == 2.0
    calm = scene_from_dict({"solver": {"frames": 12, "substeps": 4, "fps": 24},
                            "body": [{"mesh": "ball.obj", "location": [0, 0, 1], "stiffness": 0.5,
                                      "generator": {"num_candidate_centers": 40}}]}, path)
    assert calm.forces == () and calm.fingerprint() != scene.fingerprint()


@pytest.fixture(scope="module")
def wind_scene(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wind")
    return Scene.load(_scene_with(tmp, '[[force]]\nkind = "wind"\nstrength = 4.0\n'
                                        'direction = [1, 0, 0]\ndrag = 4.0\nnoise = 1.0'))


def test_a_baked_ball_in_wind_drifts_at_the_terminal_speed(wind_scene, tmp_path):
    """Through the scene file and the bake: the ball's mean velocity over its last frame is
    within 5 % of (s d + g)/k in x (e^(−k t) at 0.5 s is 14 % of it: noise off, a closed form
    of the drift over the frame)."""
    import dataclasses

    scene = dataclasses.replace(wind_scene, forces=(dataclasses.replace(wind_scene.forces[0], noise=0.0),))
    bake(scene, tmp_path)
    x = load_particles(tmp_path / PARTICLES_NPZ)["x"]
    drift = (x[-1] - x[-2]).mean(axis=0) * FPS
    k, t1, t0 = 4.0, 11 / FPS, 10 / FPS
    v_t = _terminal(4.0, (1, 0, 0), k)
    # mean velocity over the last frame of v_t (1 − e^(−k t))
    want = v_t * (1.0 + (np.exp(-k * t1) - np.exp(-k * t0)) / (k * (t1 - t0)))
    np.testing.assert_allclose(drift, want, rtol=0.05, atol=1e-9)


def test_a_resumed_bake_in_noisy_wind_equals_an_uninterrupted_one(wind_scene, tmp_path):
    ref = tmp_path / "ref"
    bake(wind_scene, ref)
    out = tmp_path / "resumed"
    frames = []
    with pytest.raises(BakeCancelled):
        bake(wind_scene, out, checkpoint_every=3, progress=lambda d, *a: frames.append(d),
             cancel=lambda: len(frames) >= 8)
    bake(wind_scene, out, checkpoint_every=3, resume=True)
    a, b = load_particles(out / PARTICLES_NPZ), load_particles(ref / PARTICLES_NPZ)
    np.testing.assert_array_equal(a["x"], b["x"])
    np.testing.assert_array_equal(a["q"], b["q"])


# --------------------------------------------------------------------------- the example
def test_the_wind_example_blows_and_the_sink_holds(tmp_path):
    """examples/wind.toml through tools.gallery.wind: the wind pushes the bodies on the ground
    along +x, the sink holds the ball it caught within its reach, and the picture is drawn."""
    from tools.gallery import wind

    result = wind.render(tmp_path, tmp_path)
    numbers = result["numbers"]
    scene = Scene.load(wind.SCENE)
    sink = next(f for f in scene.forces if f.kind == "point")
    start = {b.name: b.matrix_world[:3, 3] for b in scene.bodies}
    caught = np.asarray(numbers["light_ball"]["end"])
    assert np.linalg.norm(caught - np.asarray(sink.location)) < sink.max_distance
    for name in ("ball", "crate"):
        assert numbers[name]["end"][0] - start[name][0] > 1.0, numbers[name]
        assert numbers[name]["max_vx"] < numbers["terminal_speed"]  # friction holds them back
    assert Path(result["picture"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
