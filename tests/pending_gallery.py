"""Gallery checks that OPD does not meet yet, kept honest and NOT collected by the suite.

Each test is the physically right version of a seed observation (issue 7) that the solver does
not yet meet (numbers in the session note). pytest collects only ``test_*.py``, so these run only
when named: ``python -m pytest -q tests/pending_gallery.py``. Move a test into ``test_gallery.py``
once it passes.
"""

from __future__ import annotations

from opd_core import gallery
from test_gallery import friction_runs, timestep_runs  # noqa: F401


def test_frictionless_rider_keeps_sliding(friction_runs):
    """Without friction nothing but the sled's own bumps acts along the contact: the rider keeps
    most of its 1.5 m/s relative speed, slipping at least 80 % of 1.5 m/s × 0.3 s = 0.45 m.
    (It slips 0.34 m, 0.35 m at 192 substeps: 78 %; the rest is lost on the inelastic bumps of
    the two particle surfaces, so this needs smoother contact normals, not finer steps.)"""
    m = gallery.measure_friction(friction_runs)[friction_runs[0].label]
    assert m["rider_slip_0_3s_m"] >= 0.8 * 0.45, m

def test_timestep_matches_reference(timestep_runs):
    """At the seed's 3e-2 s step, OPD with its 8 substeps matches the 64-substep reference within
    the report's default tolerance (1 % RMS of the bounding-box diagonal, worst frame).
    (24 %: the finer runs converge — against 256 substeps 13 % at 64, 4.6 % at 128 — but 8
    substeps do not resolve the rigid box's impact on the lander's bumpy top.)"""
    m = gallery.measure_timestep(timestep_runs)
    assert m[timestep_runs[1].label]["rms_worst_pct"] <= 1.0, m

def test_timestep_landing_flat_does_not_slide(timestep_runs):
    """The seed's "sliding artefact": a box landing flat must not drift sideways. Before the
    second box reaches it, the lander's centre moves less than 1 % of its width (3 mm).
    (It drifts 1.1 / 6.0 / 11.1 / 11 mm at 1 / 8 / 64 / 256 substeps: not a time-step artefact —
    the fine bakes drift most — but the particles' bumpy bottom, whose lowest ellipsoids reach
    7 mm further down than the others and touch first, tipping the box a little on landing.)"""
    m = gallery.measure_timestep(timestep_runs)
    for run in timestep_runs[1:]:
        assert m[run.label]["lander_drift_before_contact_m"] < 0.003, (run.label, m[run.label])
