"""Soft shape matching: the particles' clusters and the whole-body fit pull every soft particle
towards its goal with an XPBD compliance (:mod:`..shape_matching`, Müller & Chentanez 2011 §4,
Macklin et al. 2016).

Per iteration: the ellipsoid moment terms, every cluster's rotation (Müller et al. 2016), the
whole-body fit of each soft body (pinned particles as pivots), then each particle gathers the
goals of the clusters that contain it and moves towards (1 − w)·(their mean) + w·(its body goal)
with w = ``BODY_GOAL_WEIGHT``: local clusters alone restore a deformation spanning k particles
only at a rate ∝ 1/k² (a Jacobi smoother), so large bodies sagged at any stiffness.
"""

from __future__ import annotations

import math

import numpy as np

from .. import shape_matching as SM
from ..settings import compliance_ratio
from .base import Stage

#: Weight of the whole-body goal in a soft particle's goal (the rest: its local clusters).
BODY_GOAL_WEIGHT = 0.2
#: Rotation-extraction sweeps of a soft body's whole-body fit, × ``rotation_iterations``: its
#: warm start (the first particle's orientation) can be far from a bent body's best rotation,
#: and one fit per body per iteration is cheap.
BODY_ROTATION_ITERATIONS = 8
#: Weight (× the body's mass) of a pinned particle in the whole-body fit of a soft body: the
#: goal pivots about the pins (1e6 like rigid contacts would cost 6 digits of the fit).
SOFT_PIN_WEIGHT = 1.0e3


class SoftShapeMatching(Stage):
    """See the module docstring. ``residual`` (N,) is each particle's distance to its goal in
    the last iteration (m)."""

    name = "soft_shape_matching"

    @staticmethod
    def needed(model, settings) -> bool:
        return model.uses_soft

    def __init__(self, model, settings, work) -> None:
        super().__init__(model, settings, work)
        n, nb = model.particle_count, model.body_count
        z = np.zeros
        h = work.h
        # XPBD compliance ratio β = 1/(ω₀h)² of every particle's goal spring
        self.beta = np.array([compliance_ratio(k, h, t) for k, t in
                              zip(model.stiffness_s, model.body_reference_step[model.body_s])])
        self.moments = z((n, 9))
        self.moments_m = z((n, 9))
        # (n, 9), not (n, 1): a broadcast operand makes numpy buffer a copy of ``moments``
        self.cluster_count = np.repeat((np.diff(model.nbr_ptr_s) + 1.0)[:, None], 9, axis=1)
        self.body_ellipsoids = z((nb, 3, 3))
        self.centre, self.rot, self.quat = z((n, 3)), z((n, 9)), z((n, 4))
        self.lam = z((n, 3))
        self.residual = z(n)
        self.soft_index = np.flatnonzero(model.soft_s)
        self.soft_residual = z(self.soft_index.shape[0])
        self.body_soft = ~model.body_rigid
        self.chunk_sums = z((model.chunk_start.shape[0], SM.NSUM))

    def prepare(self, work) -> None:
        self.lam[:] = 0.0  # XPBD multipliers start every substep at 0

    def project(self, work, iteration: int) -> None:
        model, s = self.model, self.settings
        p, qp = work.p, work.qp
        centre, quat = work.poses
        # the rest shape from the workspace: the model's, or the plastically flowed one
        x_rest, q_rest = work.x_rest, work.q_rest
        rest_centre, rest_rel = work.cluster_rest_centre, work.rest_rel
        self.launch(SM.ellipsoid_moments, qp, q_rest, model.radii_s, model.cluster_w_s, model.soft_s,
                             self.moments)
        self.launch(SM.cluster_rotations, p, qp, q_rest, x_rest, self.moments,
                             model.cluster_w_s, model.cluster_wsum_s, rest_centre,
                             model.nbr_ptr_s, model.nbr_idx_s, model.soft_s,
                             s.rotation_iterations, self.centre, self.rot, self.quat)
        self.launch(SM.rigid_chunk_sums, p, work.dp, model.m_s, model.pinned_s, rest_rel,
                            model.chunk_start, model.chunk_end, model.chunk_body, self.body_soft,
                            model.body_mass, SOFT_PIN_WEIGHT, centre, self.chunk_sums, False)
        # the particles' ellipsoid terms with their current rotations, m_j/5 = (deg_j + 1) ×
        # the cluster weight in ``moments``; summed per body in order (deterministic)
        np.multiply(self.moments, self.cluster_count, out=self.moments_m)
        self.body_ellipsoids[:] = np.add.reduceat(self.moments_m, model.body_ptr_s[:-1],
                                                  axis=0).reshape(-1, 3, 3)
        self.launch(SM.rigid_bodies_solve, self.chunk_sums, model.body_chunk_ptr, self.body_soft,
                              self.body_ellipsoids, centre, quat,
                              BODY_ROTATION_ITERATIONS * s.rotation_iterations, True)
        self.launch(SM.gather_goals, p, qp, q_rest, x_rest, self.centre, self.rot, self.quat,
                        rest_centre, model.nbr_ptr_s, model.nbr_idx_s,
                        model.soft_s, model.inv_m_s, self.beta, self.lam, self.residual,
                        rest_rel, model.body_s, centre, quat, BODY_GOAL_WEIGHT)

    def shape_residual(self) -> float:
        """RMS distance of the soft particles to their goals in the last iteration (m)."""
        r = np.take(self.residual, self.soft_index, out=self.soft_residual, mode="clip")  # (no temporaries:
        return math.sqrt(float(np.dot(r, r)) / r.shape[0]) if r.shape[0] else 0.0  # a step allocates nothing)
