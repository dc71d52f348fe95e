"""Coulomb friction of soft particles on the ground and on colliders is consistent in the step:
its limit is μ × the normal impulse the contact actually gave, whatever the substep count and
wherever in a substep an impact began.

Three ways it was not: (1) the position-level limit was μ × the penetration, and an overlap a
soft particle already had at the substep's start is pushed out only partly per substep, so the
limit charged the whole overlap in every substep and friction grew as 1/h (the sliding box below
stopped after 0.396 / 0.207 m at 16 / 64 substeps per frame instead of Coulomb's 0.408 m);
(2) the velocity pass removed the part of an impact's approach speed that the push-out had not,
frictionless, so an impact's friction depended on the phase of the contact in its substep;
(3) what a turning flat particle pressed into the ground was measured as an old overlap, and the
velocity pass stopped the centre that had to rise with its rim, so a soft box that landed while
sliding stopped a little shorter at every doubling of the substeps.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import solver_graphs as G
from test_generator_common import box, generate
from opd_core.solver import Collider, Ground, Material, Model, SolverSettings, Simulator, State

MU_S, MU_K = 0.6, 0.5
G_ACC = 9.81


def _centre(state, model):
    m = model.m_s
    return (m[:, None] * state.x).sum(0) / m.sum()


@pytest.fixture(scope="module")
def generated_box():
    """A 20 × 10 × 10 cm box from the generator, resting on z = 0: its surface cells are
    ellipsoids flattened onto the faces, which tilt in and out of the ground as they turn."""
    v, f = box((0.2, 0.1, 0.1), (0.0, 0.0, 0.0501))
    return generate(v, f, num_candidate_centers=200, seed=0)


@pytest.mark.parametrize("substeps", [16, 64, 256])
def test_a_soft_box_sliding_on_the_ground_stops_after_coulombs_distance_at_any_substep_count(
        generated_box, substeps):
    # sent off at 2 m/s: Coulomb's sliding distance v²/(2 μ_k g) = 0.408 m for μ_k = 0.5
    mat = Material(stiffness=0.5, damping=0.05, static_friction=MU_S, dynamic_friction=MU_K)
    s = SolverSettings(fps=24, substeps=substeps, iterations=2)
    model = Model.build([generated_box], mat, s,
                        ground=Ground(static_friction=MU_S, dynamic_friction=MU_K))
    state = State.rest(model, velocity=np.array([[2.0, 0.0, 0.0]]))
    sim = Simulator(model, s)
    start = _centre(state, model)
    for f in range(14):  # 0.58 s: it stops after 2 / (μ_k g) = 0.41 s
        sim.step(state, f)
    moved = _centre(state, model) - start
    expected = 2.0 ** 2 / (2.0 * MU_K * G_ACC)
    assert np.all(np.isfinite(state.x))
    assert abs(moved[0] - expected) < 0.02 * expected, (substeps, moved[0], expected)
    assert abs(moved[2]) < 2e-3, moved  # it slid; it did not hop
    assert np.abs(state.v).max() < 0.05  # and it stopped


def _one_particle_impact(surface, velocity, substeps, height):
    """A soft one-particle body (5 cm sphere) in zero gravity hits ``surface`` ('ground' or a
    collider quad at z = 0) with ``velocity``; returns its velocity well after the impact."""
    ball = G.graph_from_points([[0.0, 0.0, height]], 0.05)
    mat = Material(stiffness=0.5, damping=0.0, static_friction=MU_S, dynamic_friction=MU_K)
    s = SolverSettings(fps=24, substeps=substeps, iterations=1, gravity=(0.0, 0.0, 0.0))
    if surface == "ground":
        model = Model.build([ball], mat, s, ground=Ground(static_friction=MU_S, dynamic_friction=MU_K))
    else:  # collider friction is the mean of its own and the material's, as the ground's
        v = np.array([[-5.0, -5.0, 0.0], [5.0, -5.0, 0.0], [5.0, 5.0, 0.0], [-5.0, 5.0, 0.0]])
        quad = Collider(v, np.array([[0, 1, 2], [0, 2, 3]]), static_friction=MU_S, dynamic_friction=MU_K)
        model = Model.build([ball], mat, s, colliders=[quad])
    state = State.rest(model, velocity=np.array([velocity], dtype=np.float64))
    sim = Simulator(model, s)
    for f in range(6):
        sim.step(state, f)
    return state.v[0].copy()


@pytest.mark.parametrize("surface", ["ground", "collider"])
@pytest.mark.parametrize("substeps,height", [(7, 0.2), (12, 0.2013), (16, 0.2031), (33, 0.2077)])
def test_an_impacts_friction_is_mu_times_its_normal_impulse_wherever_its_substep_begins(surface, substeps, height):
    # approach 3 m/s, sliding 2 m/s, no bounce: the impact's normal impulse is 3 m/s (× m), so
    # Coulomb leaves 2 − μ_k·3 = 0.5 m/s of sliding, and nothing more acts (no gravity)
    v = _one_particle_impact(surface, (2.0, 0.0, -3.0), substeps, height)
    assert abs(v[2]) < 1e-9, v
    assert abs(v[0] - (2.0 - MU_K * 3.0)) < 1e-6, (substeps, height, v)


@pytest.mark.parametrize("surface", ["ground", "collider"])
@pytest.mark.parametrize("substeps,height", [(7, 0.2), (16, 0.2031)])
def test_an_impact_with_little_sliding_sticks(surface, substeps, height):
    # sliding 1 m/s < μ_s · 3 m/s: static friction stops it
    v = _one_particle_impact(surface, (1.0, 0.0, -3.0), substeps, height)
    assert np.abs(v).max() < 1e-9, v


def test_a_soft_box_landing_while_sliding_stops_at_the_same_place_at_any_substep_count(generated_box):
    # dropped 7 cm while sliding at 2 m/s: the landing's friction (μ × its normal impulse) and
    # the slide after it must not depend on the step. Its flat surface particles turn as the
    # soft box rocks on landing; measured as old overlaps (relaxed, charged to friction every
    # substep) they stopped it 1.3, 2.7, 5.3 mm shorter at each doubling of 64…1024 substeps.
    lifted = dataclasses.replace(generated_box, x=generated_box.x + [0.0, 0.0, 0.07])
    mat = Material(stiffness=0.5, damping=0.05, static_friction=MU_S, dynamic_friction=MU_K)
    ends = {}
    for substeps in (128, 256, 512):
        s = SolverSettings(fps=24, substeps=substeps, iterations=1)
        model = Model.build([lifted], mat, s, ground=Ground(static_friction=MU_S, dynamic_friction=MU_K))
        state = State.rest(model, velocity=np.array([[2.0, 0.0, 0.0]]))
        sim = Simulator(model, s)
        start = _centre(state, model)
        for f in range(14):
            sim.step(state, f)
        ends[substeps] = (_centre(state, model) - start)[0]
        assert np.abs(state.v).max() < 0.05, substeps  # stopped
    # Coulomb on the flat slide alone would give 0.41 m after landing at 0.24 m; the landing's
    # friction takes about μ × (1.17 m/s + its rebound) of the 2 m/s first
    assert 0.43 < ends[512] < 0.52, ends
    assert abs(ends[128] - ends[512]) < 1.5e-3 and abs(ends[256] - ends[512]) < 1e-3, ends
