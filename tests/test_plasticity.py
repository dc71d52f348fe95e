"""Plasticity (issue 18): strain beyond ``plastic_yield`` flows into the rest shape.

A bar bent past its yield keeps its bend once released, below it springs back; a ball dropped
hard stays flattened by an amount that converges as the substeps shrink and looks the same at
100× the size; rigid bodies never flow; ``plastic_max`` caps the permanent strain (checked
with a numpy reference of the clusters' strain); the flowed rest shape is state (a rerun and a
resume from a saved State give the same bits), and the skinned mesh shows the dent.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import solver_graphs as G
from opd_core.quaternion import quat_to_matrix_np
from opd_core.solver import Ground, Material, Model, Simulator, SolverSettings, State

CLAY = dict(stiffness=0.5, damping=0.1, plastic_yield=0.02, plastic_creep=0.5, plastic_max=0.5,
            self_collision=False)


def rigid_residual(x, x0):
    """RMS distance (m) of points ``x`` from ``x0`` after the best rigid alignment (Kabsch)."""
    a, b = x - x.mean(0), x0 - x0.mean(0)
    u, _, vt = np.linalg.svd(a.T @ b)
    r = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
    return float(np.sqrt(np.mean(np.sum((a - b @ r.T) ** 2, axis=1))))


def green_strains(model, y, qy, x_ref, q_ref):
    """numpy reference of :func:`opd_core.solver.plasticity.cluster_strains` in input order:
    ‖½(AᵀA − I)‖_F of every particle's cluster, A = A_pq A_qq⁻¹ (ellipsoid terms included)."""
    perm = model.perm
    y, qy, x_ref, q_ref = y[perm], qy[perm], x_ref[perm], q_ref[perm]
    ry, rr = quat_to_matrix_np(qy), quat_to_matrix_np(q_ref)
    d2 = model.radii_s ** 2
    w = model.cluster_w_s
    ell_pq = np.einsum("nij,nj,nkj->nik", ry, d2, rr) * (w / 5.0)[:, None, None]
    ell_qq = np.einsum("nij,nj,nkj->nik", rr, d2, rr) * (w / 5.0)[:, None, None]
    out = np.zeros(model.particle_count)
    for k in range(model.particle_count):
        members = np.concatenate([[k], model.nbr_idx_s[model.nbr_ptr_s[k]:model.nbr_ptr_s[k + 1]]])
        wk = w[members]
        cy = (wk[:, None] * y[members]).sum(0) / wk.sum()
        cr = (wk[:, None] * x_ref[members]).sum(0) / wk.sum()
        dy, dr = y[members] - cy, x_ref[members] - cr
        apq = np.einsum("n,ni,nj->ij", wk, dy, dr) + ell_pq[members].sum(0)
        aqq = np.einsum("n,ni,nj->ij", wk, dr, dr) + ell_qq[members].sum(0)
        a = apq @ np.linalg.inv(aqq)
        out[k] = np.linalg.norm(0.5 * (a.T @ a - np.eye(3)))
    return out[model.inv_perm]


# --------------------------------------------------------------------------- the stage list
def test_the_stage_runs_only_for_plastic_soft_bodies():
    s = SolverSettings(substeps=2)
    box = G.box(2, 2, 2, 0.1, (0.0, 0.0, 1.0))
    names = lambda mat: Simulator(Model.build([box], mat, s), s).stage_names()  # noqa: E731
    assert not any(n.startswith("plasticity") for n in names(Material(stiffness=0.3)))
    # yield 0 (the default) is elastic; creep 0 never flows; a rigid body cannot deform
    assert not any(n.startswith("plasticity") for n in names(Material(stiffness=0.3, plastic_creep=0.0, plastic_yield=0.1)))
    assert not any(n.startswith("plasticity") for n in names(Material(stiffness=1.0, plastic_yield=0.1)))
    assert names(Material(stiffness=0.3, plastic_yield=0.1))[-1] == "plasticity(8 particles)"


# --------------------------------------------------------------------------- the bar
def _bend_and_release(plastic_yield, load_frames=12, free_frames=16):
    """A 35 cm soft cantilever pinned at one end sags under gravity, then is let go (no pins,
    no gravity). Returns (bend under load, bend after release, simulator, state, graph); a bend
    is the RMS distance from the straight bar after the best rigid alignment."""
    bar = G.cantilever(length=8, width=2, spacing=0.05, origin=(0.0, 0.0, 1.0))
    mat = Material(**{**CLAY, "stiffness": 0.05, "plastic_yield": plastic_yield})
    s = SolverSettings(substeps=6)
    loaded = Simulator(Model.build([bar], mat, s, pins={0: np.flatnonzero(bar.x[:, 0] < 1e-9)}), s)
    state = State.rest(loaded.model)
    for f in range(load_frames):
        loaded.step(state, f)
    bent = rigid_residual(state.x, bar.x)
    strain = loaded.stages[-1].strain.max()
    free_settings = SolverSettings(substeps=6, gravity=(0.0, 0.0, 0.0))
    free = Simulator(Model.build([bar], mat, free_settings), free_settings)
    for f in range(free_frames):
        free.step(state, f)
    return bent, rigid_residual(state.x, bar.x), strain, state, bar


def test_a_bar_bent_past_its_yield_keeps_its_bend():
    bent, after, strain, state, bar = _bend_and_release(0.01)
    assert strain > 0.01 and bent > 0.01  # it was strained past the yield, and bent by > 1 cm
    assert after > 0.9 * bent, (bent, after)
    # the rest shape itself is bent, and the body sits in it
    assert rigid_residual(state.x_rest, bar.x) > 0.9 * bent
    assert rigid_residual(state.x, state.x_rest) < 0.02 * bent


def test_a_bar_bent_below_its_yield_springs_back_within_one_percent():
    bent, after, strain, state, bar = _bend_and_release(0.3)
    assert 0.0 < strain < 0.3 and bent > 1e-3
    assert after < 0.01 * bent, (bent, after)
    np.testing.assert_array_equal(state.x_rest, bar.x)  # nothing flowed


# --------------------------------------------------------------------------- the ball
def _drop(substeps, scale=1.0, frames=10, material=None, bodies=None):
    """A 20 cm ball (33 particles) dropped at 5 m/s onto the ground from 5 cm above it; lengths
    × ``scale``, speeds × √scale, the frame time × √scale (the same motion, Froude-scaled)."""
    ball = bodies or [G.ball(0.1 * scale, 0.05 * scale, (0.0, 0.0, 0.15 * scale))]
    s = SolverSettings(fps=24.0 / np.sqrt(scale), substeps=substeps)
    model = Model.build(ball, material or Material(**CLAY), s, ground=Ground())
    sim = Simulator(model, s)
    velocity = np.zeros((len(ball), 3))
    velocity[:, 2] = -5.0 * np.sqrt(scale)
    state = State.rest(model, velocity=velocity)
    for f in range(frames):
        sim.step(state, f)
    return sim, state


def flattening(state, x0):
    """1 − (height of the rest shape) / (its original height): permanent flattening."""
    return 1.0 - np.ptp(state.x_rest[:, 2]) / np.ptp(x0[:, 2])


@pytest.fixture(scope="module")
def drops():
    x0 = G.ball(0.1, 0.05, (0.0, 0.0, 0.15)).x
    return x0, {n: _drop(n) for n in (4, 8, 16)}


def test_a_ball_dropped_hard_stays_flattened_by_an_amount_that_converges(drops):
    x0, runs = drops
    f = {n: flattening(state, x0) for n, (sim, state) in runs.items()}
    assert f[16] > 0.1, f  # a lasting dent
    # the differences shrink at least as fast as first order (measured: 0.20 then 0.07)
    assert abs(f[16] - f[8]) < 0.6 * abs(f[8] - f[4]), f
    assert abs(f[16] - f[8]) < 0.25 * f[16], f
    # it rests in its new shape
    sim, state = runs[8]
    assert rigid_residual(state.x, state.x_rest) < 0.02 * np.ptp(x0[:, 2])


def test_the_same_drop_at_100_times_the_size_flattens_alike(drops):
    x0, runs = drops
    sim, state = _drop(8, scale=100.0)
    big = flattening(state, 100.0 * (x0 - [0.0, 0.0, 0.15]) + [0.0, 0.0, 15.0])
    small = flattening(runs[8][1], x0)
    assert abs(big - small) < 0.02 * small, (big, small)


def test_plastic_max_caps_the_permanent_strain():
    sim, state = _drop(8, material=Material(**{**CLAY, "plastic_max": 0.1}))
    model = sim.model
    x0, q0 = model.rest_positions(), model.to_input_order(model.q_rest_s)
    permanent = green_strains(model, state.x_rest, state.q_rest, x0, q0)
    assert permanent.max() > 0.05  # it flowed ...
    assert permanent.max() < 0.1 * 1.05, permanent.max()  # ... up to the cap, one substep over at most
    # the kernel's strains match the numpy reference
    np.testing.assert_allclose(model.to_input_order(sim.stages[-1].permanent), permanent,
                               rtol=1e-6, atol=1e-9)
    elastic = green_strains(model, state.x, state.q, state.x_rest, state.q_rest)
    assert elastic.max() > 0.0


def test_rigid_bodies_never_flow():
    """A rigid and a soft body of the same plastic material dropped together: only the soft
    one's rest shape changes."""
    soft = G.ball(0.1, 0.05, (0.0, 0.0, 0.15))
    rigid = G.ball(0.1, 0.05, (0.5, 0.0, 0.15))
    mats = [Material(**CLAY), Material(**{**CLAY, "stiffness": 1.0})]
    s = SolverSettings(substeps=8)
    model = Model.build([soft, rigid], mats, s, ground=Ground())
    sim = Simulator(model, s)
    state = State.rest(model, velocity=[[0.0, 0.0, -5.0], [0.0, 0.0, -5.0]])
    for f in range(8):
        sim.step(state, f)
    k_soft, k_rigid = model.object_slice(0), model.object_slice(1)
    np.testing.assert_array_equal(state.x_rest[k_rigid], rigid.x)
    np.testing.assert_array_equal(state.q_rest[k_rigid], rigid.q)
    assert np.abs(state.x_rest[k_soft] - soft.x).max() > 0.01


# --------------------------------------------------------------------------- state
def test_a_rerun_and_a_resume_from_a_saved_state_give_the_same_bits(drops, tmp_path):
    _, runs = drops
    sim, reference = runs[4]
    model = sim.model
    first = Simulator(model, model.settings)
    velocity = np.array([[0.0, 0.0, -5.0]])
    state = State.rest(model, velocity=velocity)
    for f in range(5):
        first.step(state, f)
    state.save(tmp_path / "half.npz")
    resumed = State.load(tmp_path / "half.npz")
    again = Simulator(model, model.settings)
    for f in range(5, 10):
        again.step(resumed, f)
    for name in ("x", "v", "q", "omega", "x_rest", "q_rest"):
        np.testing.assert_array_equal(getattr(resumed, name), getattr(reference, name), err_msg=name)


def test_the_skinned_mesh_shows_the_dent(drops):
    """Skinning binds to the original rest shape and follows the particles' poses: the mesh
    of a flattened ball is flattened as much as its particles (nothing re-binds)."""
    from opd_core.skinning import SkinningWeights, skin_lbs

    x0, runs = drops
    sim, state = runs[8]
    model = sim.model
    rng = np.random.default_rng(0)
    d = rng.normal(size=(200, 3))
    verts = 0.1 * d / np.linalg.norm(d, axis=1, keepdims=True) + [0.0, 0.0, 0.15]
    q0 = model.to_input_order(model.q_rest_s)
    weights = SkinningWeights.compute(verts, x0, q0, model.radii_s[model.inv_perm])
    skinned = skin_lbs(weights, state.x, state.q)
    ratio_mesh = np.ptp(skinned[:, 2]) / np.ptp(verts[:, 2])
    ratio_particles = np.ptp(state.x[:, 2]) / np.ptp(x0[:, 2])
    # flattened by at least half as much as the particle centres (the vertices keep their
    # offsets from the particles, which turn but do not shrink)
    assert ratio_mesh < 0.9 and 1.0 - ratio_mesh > 0.5 * (1.0 - ratio_particles), (
        ratio_mesh, ratio_particles)
    # bound to the original rest shape: the particles there give the mesh back
    np.testing.assert_allclose(skin_lbs(weights, x0, q0), verts, atol=1e-12)


# --------------------------------------------------------------------------- the example, baked
@pytest.fixture(scope="module")
def clay_scene():
    from tools.gallery.plasticity import load_clay_scene

    return load_clay_scene().with_overrides(frames=16)


@pytest.fixture(scope="module")
def clay_bake(clay_scene, tmp_path_factory):
    from tools.gallery.scenes import bake_run

    return bake_run(clay_scene, tmp_path_factory.mktemp("clay_drop"))


def test_the_example_clay_ball_stays_flattened_in_the_baked_mesh(clay_bake):
    """examples/clay_drop.toml: both balls squash on impact; the elastic one springs back, the
    clay one's PC2 mesh stays flattened."""
    from tools.gallery.plasticity import measure_plasticity

    numbers = measure_plasticity(clay_bake)
    elastic, clay = numbers["elastic"], numbers["clay"]
    assert elastic["lowest_height"] < 0.95 and clay["lowest_height"] < 0.8, numbers
    assert clay["final_height"] < 0.8 and clay["final_height_spread_last_quarter"] < 0.01, numbers
    assert elastic["final_height"] > clay["final_height"] + 0.15, numbers


def test_a_resumed_plastic_bake_equals_an_uninterrupted_one(clay_scene, clay_bake, tmp_path):
    """The flowed rest shape is in the checkpoint's state: cancel after 9 frames (checkpoint
    after 7, past the impact), resume, and every output byte is the same."""
    from opd_core.bake import bake
    from opd_core.errors import BakeCancelled

    frames = []
    with pytest.raises(BakeCancelled):
        bake(clay_scene, tmp_path, checkpoint_every=3, progress=lambda d, *a: frames.append(d),
             cancel=lambda: len(frames) >= 9)
    result = bake(clay_scene, tmp_path, checkpoint_every=3, resume=True)
    assert result.resumed_from == 7
    for name in ("elastic.pc2", "clay.pc2", "particles.npz"):
        assert (tmp_path / name).read_bytes() == (clay_bake.out_dir / name).read_bytes(), name


@pytest.mark.parametrize("keys, named", [
    ("plastic_yield = -0.1", "plastic_yield"),
    ("plastic_creep = 1.5", "plastic_creep"),
    ("plastic_yield = 0.2\nplastic_max = 0.1", "plastic_max"),
])
def test_bad_plastic_keys_in_a_scene_file_name_the_key(tmp_path, keys, named):
    from opd_core.errors import InputError
    from opd_core.scene import Scene

    mesh = Path(__file__).resolve().parents[1] / "examples" / "meshes" / "ball.obj"
    path = tmp_path / "bad.toml"
    path.write_text(f'[solver]\nframes = 2\n\n[[body]]\nname = "clay"\nmesh = "{mesh}"\n{keys}\n')
    with pytest.raises(InputError, match=named) as info:
        Scene.load(path)
    assert "clay" in str(info.value) or "body" in str(info.value), info.value


@pytest.mark.parametrize("substeps", [2, 8])
def test_creep_is_the_fraction_per_reference_step_at_any_substeps(substeps):
    """A box held stretched (every particle pinned) with a yield of ~0: the rest shape closes
    the gap to the held shape by 1 − (1 − creep)^(t/T) after a time t, T the body's reference
    step, whatever the substeps (an exact exponential per substep)."""
    box = G.box(3, 3, 3, 0.05, (0.0, 0.0, 1.0))
    centre = box.x.mean(0)
    held = centre + (box.x - centre) * [1.1, 1.0, 1.0 / 1.1]
    creep = 0.3
    mat = Material(stiffness=0.5, plastic_yield=1e-9, plastic_creep=creep, plastic_max=0.5,
                   self_collision=False)
    s = SolverSettings(substeps=substeps)
    model = Model.build([box], mat, s, pins={0: (np.arange(box.particle_count), lambda t: held)})
    sim = Simulator(model, s)
    state = State.rest(model)
    state.x[:] = held
    sim.step(state, 0)
    gap = np.linalg.norm(state.x_rest - held) / np.linalg.norm(box.x - held)
    expected = (1.0 - creep) ** (state.time / model.body_reference_step[0])
    assert abs(gap - expected) < 1e-6, (gap, expected)
