"""Damping of non-rigid motion (PBD 2007, §3.5) and of the goal springs.

Each body's velocity field is moved towards its rigid part — the mass centre's velocity and
ω = I⁻¹L, the particles' own spins included — by the per-substep factor of
:func:`..settings.damping_per_substep` (the material's damping and the goal springs' ζ₀), so
rigid motion survives. Measured about the substep's midpoints: there the chord velocity
(p − x)/h of a rigid rotation is exactly a rigid field ω' × r, so damping leaves a spin
untouched.
"""

from __future__ import annotations

import numpy as np

from .. import integrate as I
from ..settings import damping_per_substep
from .base import Stage


def damping_factors(model, settings) -> np.ndarray:
    """Per body (B,): the fraction of non-rigid velocity removed per substep (0 for rigid)."""
    h = 1.0 / (settings.fps * settings.substeps)
    return np.array([0.0 if r else damping_per_substep(d, h, t, k) for d, r, t, k in
                     zip(model.body_damping, model.body_rigid, model.body_reference_step,
                         model.body_stiffness)])


class Damping(Stage):
    name = "damping"

    @staticmethod
    def needed(model, settings) -> bool:
        return bool(np.any(damping_factors(model, settings) > 0.0))

    @staticmethod
    def workspace_arrays(model, settings) -> set[str]:
        return {"shape"}

    def __init__(self, model, settings, work) -> None:
        super().__init__(model, settings, work)
        self.factor = damping_factors(model, settings)
        self.active = self.factor > 0.0
        self.sums = np.zeros((model.chunk_start.shape[0], 16))
        self.body_motion = np.zeros((model.body_count, 9))
        self.x_mid = np.zeros((model.particle_count, 3))

    def velocities(self, work) -> None:
        model = self.model
        x, v, omega = work.x, work.v, work.omega
        xm = self.x_mid
        np.multiply(v, -0.5 * work.h, out=xm)
        xm += x
        self.launch(I.damping_chunk_sums, xm, v, omega, model.m_s, work.shape, model.chunk_start,
                             model.chunk_end, model.chunk_body, model.body_ptr_s, self.active,
                             self.sums)
        self.launch(I.damping_bodies, self.sums, model.body_chunk_ptr, self.active, model.body_ptr_s, xm,
                         self.body_motion)
        self.launch(I.damping_apply, xm, v, omega, model.body_s, model.inv_m_s, self.body_motion, self.factor)
