"""Material behaviour does not depend on the solver settings: finer settings converge."""

from __future__ import annotations

import numpy as np

import solver_graphs as G
from opd_core.solver import Ground, Material, Model, SolverSettings, State, Simulator


def _differences(values):
    return np.abs(np.diff(values))


def _cantilever_sag(substeps, iterations=1):
    beam = G.cantilever(8, 2, 0.1)
    end = np.flatnonzero(beam.x[:, 0] < 1e-9)
    tip = np.flatnonzero(beam.x[:, 0] > 0.65)
    s = SolverSettings(substeps=substeps, iterations=iterations)
    # 0.005: every soft body has a whole-body cluster now (the sag under gravity is ~g/(w ω₀²),
    # see opd_core.solver.settings), so a visibly sagging beam needs a soft material; damping
    # 0.6 so that the tip has nearly settled at 0.5 s (the sag is not sampled mid-swing)
    model = Model.build([beam], Material(stiffness=0.005, damping=0.6, self_collision=False), s,
                        pins={0: end})
    state = State.rest(model)
    sim = Simulator(model, s)
    for f in range(12):
        sim.step(state, f)
    return float(state.x[tip, 2].mean() - beam.x[tip, 2].mean())


def test_soft_cantilever_sag_converges_as_substeps_double():
    sags = [_cantilever_sag(s) for s in (4, 8, 16, 32)]
    d = _differences(sags)
    # each doubling at least ~halves the change, unless it has converged to 5e-4 already
    assert np.all((d[1:] < 0.6 * d[:-1]) | (d[1:] < 5e-4 * abs(sags[-1]))), sags
    assert d[-1] < 0.02 * abs(sags[-1]), sags
    assert sags[-1] < -0.1  # it does sag


def test_soft_cantilever_sag_does_not_depend_on_iterations():
    # XPBD: more iterations solve the same compliant system more exactly, not a stiffer one
    one, four = _cantilever_sag(32, 1), _cantilever_sag(32, 4)
    assert abs(one - four) < 0.01 * abs(four)


def _ball_rebound(substeps):
    ball = G.ball(0.15, 0.05, (0.0, 0.0, 0.35))
    s = SolverSettings(substeps=substeps)
    model = Model.build([ball], Material(stiffness=0.3, damping=0.0, self_collision=False), s,
                        ground=Ground())
    state = State.rest(model)
    sim = Simulator(model, s)
    m = model.to_input_order(model.m_s)
    heights = []
    for f in range(24):
        sim.step(state, f)
        heights.append(float((m * state.x[:, 2]).sum() / m.sum()))
    low = int(np.argmin(heights))
    assert 3 < low < 20  # it hit the ground and came back up
    return max(heights[low:])


def test_soft_ball_rebound_converges_as_substeps_double():
    tops = [_ball_rebound(s) for s in (8, 16, 32, 64)]
    d = _differences(tops)
    assert np.all(d[1:] < 0.6 * d[:-1]), tops
    assert d[-1] < 0.05 * tops[-1], tops
    # a rebound: the centre starts at 0.35 and comes to rest at 0.125 (the goal springs are
    # damped at ζ₀ = 0.5, so some of the landing's energy comes back)
    assert tops[-1] > 0.15
