"""Goal springs: particles pulled towards where an animation puts them (:class:`~.model.Goal`).

Each goal particle i is tied to its target g_i (at the substep's end) by an XPBD constraint
C = p_i − g_i with the compliance ratio β_i = 1/(ω₀h)² of its stiffness (weight × goal
stiffness, :func:`~.settings.compliance_ratio`), the same spring the soft shape matching uses:
Δλ = (−C − β λ)/(1 + β), p += Δλ (Macklin et al. 2016, eq. 18 with one particle of inverse
mass w: the w cancels). β = 0 puts the particle on its target. The velocity pass then removes
the fraction ``damp`` of the velocity relative to the target's, (g_end − g_start)/h.
"""

from __future__ import annotations

from ..jit import kernel


@kernel
def goal_project(p, target, beta, lam, idx):
    """One XPBD pass over the goal particles ``idx`` (G,): ``p`` (N, 3) moved towards
    ``target`` (N, 3); ``lam`` (N, 3) accumulates each constraint's λ over the substep."""
    for a in range(idx.shape[0]):
        i = idx[a]
        b = beta[i]
        for c in range(3):
            d = (target[i, c] - p[i, c] - b * lam[i, c]) / (1.0 + b)
            lam[i, c] += d
            p[i, c] += d


@kernel
def goal_damp(v, target, target_start, inv_h, damp, idx):
    """v_i += damp_i ((g_end − g_start)/h − v_i) for the goal particles ``idx``."""
    for a in range(idx.shape[0]):
        i = idx[a]
        f = damp[i]
        if f == 0.0:
            continue
        for c in range(3):
            v[i, c] += f * ((target[i, c] - target_start[i, c]) * inv_h - v[i, c])
