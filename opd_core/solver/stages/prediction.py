"""Step 1 of the method: the prediction (Müller & Chentanez 2011, §3).

v += h g; p = x + h v plus the centripetal term of each unpinned body's spin; q_p = exp(ω h) q
exactly (:func:`.integrate.predict`). The spin of a body is its pose's angular velocity for a
rigid body and ω = I⁻¹L of its particles for a soft one (as the damping computes it). Then each
body's rotation is warm-started from its predicted orientations: the fits of the solver loop
only have to find the small residual, and no spin is lost.
"""

from __future__ import annotations

import numpy as np

from .. import integrate as I
from .base import Stage


class Prediction(Stage):
    """Always runs, before every other stage's ``prepare`` (see the module docstring)."""

    name = "prediction"

    @staticmethod
    def workspace_arrays(model, settings) -> set[str]:
        # a soft body's spin sums its particles' own spins, which need their shapes
        return {"shape"} if model.uses_soft else set()

    def __init__(self, model, settings, work) -> None:
        super().__init__(model, settings, work)
        nb = model.body_count
        self.spin_on = ~model.body_pinned
        self.spin_centre, self.spin = np.zeros((nb, 3)), np.zeros((nb, 3))
        if model.uses_soft:
            self.spin_sums = np.zeros((model.chunk_start.shape[0], 16))
            self.spin_motion = np.zeros((nb, 9))
            self.spin_soft = ~model.body_rigid & ~model.body_pinned

    def predict(self, work) -> None:
        model, s = self.model, self.settings
        self._body_spin(work)
        gx, gy, gz = s.gravity
        self.launch(I.predict, work.x, work.v, work.q, work.omega, model.inv_m_s, gx, gy, gz, work.h,
                  s.max_rotation, work.p, work.qp, model.body_s, self.spin_on, self.spin_centre,
                  self.spin)
        if model.body_count:
            work.body_orientations(work.qp, work.poses.quat)

    def _body_spin(self, work) -> None:
        """Centre and angular velocity of each body for the prediction: a rigid body's pose
        centre and spin; a soft body's mass centre and ω = I⁻¹L."""
        model = self.model
        first = model.body_ptr_s[:-1]
        self.spin_centre[:] = work.poses.centre
        self.spin[:] = work.omega[first]
        if model.uses_soft:
            self.launch(I.damping_chunk_sums, work.x, work.v, work.omega, model.m_s, work.shape,
                                 model.chunk_start, model.chunk_end, model.chunk_body,
                                 model.body_ptr_s, self.spin_soft, self.spin_sums)
            self.launch(I.damping_bodies, self.spin_sums, model.body_chunk_ptr, self.spin_soft,
                             model.body_ptr_s, work.x, self.spin_motion)
            soft = self.spin_soft
            self.spin_centre[soft] = self.spin_motion[soft, 0:3]
            self.spin[soft] = self.spin_motion[soft, 6:9]
