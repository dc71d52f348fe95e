"""The numba step against the plain numpy reference (tests/naive_solver.py), to round-off."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import polar

import solver_graphs as G
from naive_solver import NaiveSolver, ellipsoid_moment
from opd_core.quaternion import quat_multiply_np, quat_to_matrix_np
from opd_core.solver import Ground, Material, Model, SolverSettings, State, Simulator
from opd_core.solver.linalg import extract_rotation


def test_rotation_extraction_matches_polar_decomposition():
    rng = np.random.default_rng(3)
    for _ in range(50):
        a = rng.normal(size=(3, 3))
        if np.linalg.det(a) < 0:
            a[:, 0] *= -1
        q = extract_rotation(*a.ravel(), 1.0, 0.0, 0.0, 0.0, 200)
        r, _ = polar(a)
        assert np.allclose(quat_to_matrix_np(np.array(q)), r, atol=1e-7)


def test_rotation_extraction_survives_degenerate_and_tiny_matrices():
    for a in (np.zeros((3, 3)), np.outer([1, 0, 0], [0, 1, 0]) * 1e-14, -np.eye(3), np.eye(3) * 1e-15):
        q = np.array(extract_rotation(*a.ravel(), 1.0, 0.0, 0.0, 0.0, 20))
        assert np.all(np.isfinite(q)) and abs(np.linalg.norm(q) - 1) < 1e-12
    # tiny but well conditioned: scale-free convergence
    rot = quat_to_matrix_np(np.array([np.cos(0.4), np.sin(0.4), 0, 0]))
    q = np.array(extract_rotation(*(rot * 1e-13).ravel(), 1.0, 0.0, 0.0, 0.0, 50))
    assert np.allclose(quat_to_matrix_np(q), rot, atol=1e-9)


def test_ellipsoid_moment_has_current_rotation_left_and_rest_rotation_right():
    # one particle with a non-trivial rest orientation, turned rigidly by R: A must polar to R
    rng = np.random.default_rng(5)
    q_rest = G.random_rotations(1, 7)[0]
    turn = G.random_rotations(1, 8)[0]
    q_now = quat_multiply_np(turn, q_rest)
    radii = np.array([0.3, 0.1, 0.02])
    a = ellipsoid_moment(q_now, q_rest, radii, 2.0)
    r, _ = polar(a)
    assert np.allclose(r, quat_to_matrix_np(turn), atol=1e-10)
    # the transposed order (a common mistake) does not give R
    wrong = 0.4 * quat_to_matrix_np(q_rest) @ np.diag(radii**2) @ quat_to_matrix_np(q_now).T
    assert not np.allclose(polar(wrong)[0], quat_to_matrix_np(turn), atol=1e-3)
    del rng


def _scenes():
    soft_box = G.jittered(G.box(3, 3, 2, 0.1, (0.0, 0.0, 0.035)), seed=1)
    rigid_box = G.jittered(G.box(2, 3, 2, 0.1, (0.02, 0.05, 0.4)), seed=2)
    chain = G.chain(5, 0.1, (0.0, 0.0, 0.5), flat=True)
    tilted = Ground(height=0.0, normal=(0.3, 0.0, 1.0), static_friction=0.4, dynamic_friction=0.3)
    return {
        "soft+ground+friction+damping+self": (
            [soft_box], [Material(stiffness=0.3, damping=0.2, bounce=0.5)], Ground(bounce=0.3), None),
        "rigid+tilted ground": ([rigid_box.__class__(**{**rigid_box.__dict__, "x": rigid_box.x - [0, 0, 0.35]})],
                                [Material(stiffness=1.0)], tilted, None),
        "soft+rigid pairs": ([soft_box, rigid_box.__class__(**{**rigid_box.__dict__, "x": rigid_box.x - [0, 0, 0.2]})],
                             [Material(stiffness=0.05, damping=0.0), Material(stiffness=1.0, bounce=0.4)],
                             Ground(), None),
        "pinned soft chain": ([chain], [Material(stiffness=0.8, damping=0.0)], None, {0: [0]}),
        "rigid on rigid": ([rigid_box.__class__(**{**rigid_box.__dict__, "x": rigid_box.x - [0, 0, 0.3]}),
                            rigid_box.__class__(**{**rigid_box.__dict__, "x": rigid_box.x - [0.03, 0, 0.12]})],
                           [Material(stiffness=1.0, static_friction=0.4, dynamic_friction=0.3), Material(stiffness=1.0, bounce=0.3)],
                           Ground(static_friction=0.5, dynamic_friction=0.4), None),
        "face normals, soft+rigid on rigid": (
            [G.with_face_normals(G.moved(soft_box, (0.0, 0.0, 0.25))),
             G.with_face_normals(rigid_box.__class__(**{**rigid_box.__dict__, "x": rigid_box.x - [0, 0, 0.3]})),
             G.with_face_normals(rigid_box.__class__(**{**rigid_box.__dict__, "x": rigid_box.x - [0.03, 0, 0.12]}))],
            [Material(stiffness=0.2), Material(stiffness=1.0, static_friction=0.4, dynamic_friction=0.3),
             Material(stiffness=1.0, bounce=0.3)],
            Ground(static_friction=0.5, dynamic_friction=0.4), None),
        # a heavy rigid box on a light soft sheet on the ground: the ground holds the sheet
        # against the box's push (supports.hold_factor; rows.held < 1 below)
        "holds: heavy rigid on soft sheet": (
            [G.jittered(G.box(3, 3, 1, 0.1, (0.0, 0.0, 0.045), density=10.0), seed=3),
             G.jittered(G.box(2, 2, 2, 0.1, (0.05, 0.05, 0.135), density=10000.0), seed=4)],
            [Material(stiffness=0.2, static_friction=0.5, dynamic_friction=0.4), Material(stiffness=1.0)],
            Ground(static_friction=0.5, dynamic_friction=0.4), None),
    }


@pytest.mark.parametrize("name", list(_scenes()))
def test_numba_step_matches_numpy_reference(name):
    graphs, materials, ground, pins = _scenes()[name]
    settings = SolverSettings(fps=24.0, substeps=3, iterations=2)
    model = Model.build(graphs, materials, settings, ground=ground, pins=pins)
    rng = np.random.default_rng(11)
    state = State.rest(model, velocity=rng.normal(size=(len(graphs), 3)) * 0.5,
                       angular_velocity=rng.normal(size=(len(graphs), 3)))
    # perturb so that every cluster has work to do
    state.x += rng.normal(size=state.x.shape) * 0.004 * (~model.to_input_order(model.pinned_s))[:, None]
    state.omega += rng.normal(size=state.omega.shape)
    sim = Simulator(model, settings)
    ref = NaiveSolver(model, settings)
    xs = [model.to_solver_order(a).copy() for a in (state.x, state.v, state.q, state.omega)]
    for frame in range(3):
        sim.step(state, frame)
        ref.step(*xs)
        # velocities are position differences over h = 1/72 s: their round-off is 72× larger
        # (and contacts enter the rigid fit with 10⁶ weights, which cost digits in both)
        for got, want, tol in zip((state.x, state.v, state.q, state.omega), xs, (1e-10, 1e-8, 1e-10, 3e-8)):
            got_s = model.to_solver_order(got)
            scale = max(1.0, float(np.abs(want).max()))
            assert np.abs(got_s - want).max() < tol * scale, name
    held = [float(rows.held.min()) for stage in sim.stages for rows in vars(stage).values()
            if hasattr(rows, "held")]
    if name.startswith("holds"):
        assert min(held) < 0.5, "the scene must exercise the ground's hold on a soft partner"
    assert model.stages()["ground"] == (ground is not None)
    assert model.stages()["face_normals"] == name.startswith("face normals")
