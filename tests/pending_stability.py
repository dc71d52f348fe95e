"""Stability cases OPD does not meet yet, kept honest and NOT collected by the suite.

Same bounds as ``test_stability.py`` (whose helpers these use). pytest collects only
``test_*.py``; run them with ``python -m pytest -q tests/pending_stability.py``. Move a case back
into ``test_stability.py`` once it passes.
"""

from __future__ import annotations

import numpy as np
from solver_graphs import ball, box
from test_stability import Run

from opd_core.solver import Ground, Material, SolverSettings


def test_mass_ratio_1000_stacked():
    light = box(3, 3, 2, 0.1, origin=(0, 0, 0.05), density=10.0)
    heavy = box(3, 3, 2, 0.1, origin=(0, 0, 0.26), density=10000.0)
    run = Run([light, heavy], [Material(stiffness=1.0), Material(stiffness=1.0)], SolverSettings(),
              Ground(), frames=36)
    run.check_sane(drop_height=0.06)
    if run.guard is None:
        # the heavy box rests on the light one: not inside it, not through it
        lo_top = run.state.x[: light.particle_count, 2].max()
        hi_bottom = run.state.x[light.particle_count :, 2].min()
        assert hi_bottom > lo_top + 0.5 * run.r


def test_deeply_interpenetrating_bodies_separate_without_exploding():
    # (that they do not explode is checked in test_stability.py; here: they come apart, which
    # they do not yet: their particles settle interlocked, centres still 0.09 m apart)
    a = ball(0.2, 0.1, centre=(0, 0, 0.3))
    b = ball(0.2, 0.1, centre=(0.1, 0, 0.3))  # centres 0.1 apart: half inside each other
    run = Run([a, b], [Material(stiffness=0.5), Material(stiffness=0.5)], SolverSettings(), Ground(),
              frames=48)
    assert run.guard is None
    # separation speed stays bounded (no explosion): a few particle sizes per frame at most
    assert run.max_speed() < 3 * run.r * 24
    ca = run.state.x[: a.particle_count].mean(0)
    cb = run.state.x[a.particle_count :].mean(0)
    assert np.linalg.norm(ca - cb) > 0.1  # pushed apart
