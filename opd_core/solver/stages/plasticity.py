"""Plasticity: strain beyond a material's yield flows into the soft body's rest shape
(:mod:`..plasticity`; Müller et al. 2004 §4, O'Brien et al. 2002).

After every substep's velocity passes, for the particles of plastic bodies
(:attr:`~..settings.Material.plastic`):

1. every cluster's elastic strain ε (current shape against the flowed rest shape) and permanent
   strain ε_p (flowed rest shape against the original one), Green strains
   (:func:`..plasticity.cluster_strains`);
2. each plastic body's best rigid pose (T, R) of its current shape against its flowed rest shape
   (the whole-body fit of :mod:`..shape_matching`);
3. beyond the yield, a fraction φ of each particle's elastic displacement in the body's rest
   frame becomes permanent (:func:`..plasticity.plastic_flow`), capped so that ε_p stays within
   ``plastic_max`` (to first order; :func:`..plasticity.cap_permanent` takes back what went
   over after all);
4. the cluster rest centres, the bodies' rest centres and the rest positions relative to them
   follow (what the soft shape matching and the whole-body goal read from the workspace).

``plastic_creep`` c is the fraction per reference step T of the body
(:func:`..settings.reference_step`); a substep h flows 1 − (1 − c)^(h/T), an exact exponential,
so a bake flows alike at any substeps (c = 1: at once).

The flowed rest shape is bake state: it lives here (not in the shared Model) and goes in and out
with the :class:`~..state.State` (``x_rest``, ``q_rest`` in input order), so a checkpoint holds it
and a resumed bake equals an uninterrupted one. Rigid bodies never flow; the skinning keeps its
binding to the original rest shape (the particles' poses carry the dent to the mesh), and the
self-contact exclusion of neighbours keeps the original rest distances.
"""

from __future__ import annotations

import numpy as np

from .. import plasticity as P
from .. import shape_matching as SM
from .base import Stage
from .soft import BODY_ROTATION_ITERATIONS, SOFT_PIN_WEIGHT


def plastic_particles(model) -> np.ndarray:
    """(N,) bool, solver order: particles of bodies whose material flows (never rigid ones)."""
    plastic = np.array([m.plastic for m in model.materials], dtype=np.bool_)
    return plastic[model.object_s] & ~model.rigid_s


class Plasticity(Stage):
    """See the module docstring. ``strain`` / ``permanent`` (N,) are the clusters' elastic and
    permanent Green strains of the last substep (dimensionless)."""

    name = "plasticity"

    @staticmethod
    def needed(model, settings) -> bool:
        return bool(np.any(plastic_particles(model)))

    def __init__(self, model, settings, work) -> None:
        super().__init__(model, settings, work)
        n, nb = model.particle_count, model.body_count
        z = np.zeros
        mats = [model.materials[k] for k in model.object_s]
        self.plastic = plastic_particles(model)
        self.yield_strain = np.array([m.plastic_yield for m in mats])
        self.max_strain = np.array([m.plastic_max for m in mats])
        creep = np.array([m.plastic_creep for m in mats])
        steps = model.body_reference_step[model.body_s]
        # exact exponential of h over the body's reference step: the same flow at any substeps
        self.rate = np.where(self.plastic, 1.0 - (1.0 - creep) ** (work.h / steps), 0.0)
        self.body_plastic = np.zeros(nb, dtype=np.bool_)
        self.body_plastic[model.body_s[self.plastic]] = True
        # the rest shape: the model's original one, and the flowed one the workspace hands out
        self.x_rest0, self.q_rest0 = model.x_rest_s, model.q_rest_s
        self.x_rest, self.q_rest = model.x_rest_s.copy(), model.q_rest_s.copy()
        self.cluster_rest_centre = z((n, 3))
        self.body_rest_centre = z((nb, 3))
        self.rest_rel = z((n, 3))
        work.x_rest, work.q_rest = self.x_rest, self.q_rest
        work.cluster_rest_centre, work.rest_rel = self.cluster_rest_centre, self.rest_rel
        self._derive()
        self.strain, self.permanent = z(n), z(n)
        # the clusters' volume ratios det A (elastic, permanent): flow follows the shape and does
        # not restore volume (a squashed ball keeps what it lost), shown here for reports
        self.volume_now, self.volume = z(n), z(n)
        self.flowed = np.zeros(n, dtype=np.bool_)
        self.permanent_after = z(n)
        self.x_prev, self.q_prev = z((n, 3)), z((n, 4))
        self.moments_now, self.moments_rest, self.moments_orig = z((n, 9)), z((n, 9)), z((n, 9))
        self.moments_m = z((n, 9))
        # A_qq's ellipsoid terms of the original rest shape (constant)
        self.moments_base = z((n, 9))
        self.launch(SM.ellipsoid_moments, self.q_rest0, self.q_rest0, model.radii_s,
                    model.cluster_w_s, self.plastic, self.moments_base)
        self.cluster_count = (np.diff(model.nbr_ptr_s) + 1.0)[:, None]
        self.body_ellipsoids = z((nb, 3, 3))
        self.centre, self.quat = z((nb, 3)), z((nb, 4))
        self.chunk_sums = z((model.chunk_start.shape[0], SM.NSUM))
        self._first = model.body_ptr_s[:-1]

    def label(self) -> str:
        return f"{self.name}({int(self.plastic.sum())} particles)"

    # ------------------------------------------------------------ the rest shape as state
    def load(self, state) -> None:
        """The flowed rest shape of ``state`` (or the original one if it has none)."""
        model = self.model
        if state.x_rest is None:
            self.x_rest[:] = self.x_rest0
            self.q_rest[:] = self.q_rest0
        else:
            self.x_rest[:] = state.x_rest[model.perm]
            self.q_rest[:] = state.q_rest[model.perm]
        self._derive()

    def store(self, state) -> None:
        state.x_rest = self.model.to_input_order(self.x_rest)
        state.q_rest = self.model.to_input_order(self.q_rest)

    def _derive(self) -> None:
        """Cluster rest centres, body rest centres (mass centres) and r̄ = x̄ − c̄_b."""
        model = self.model
        self.launch(P.cluster_rest_centres, self.x_rest, model.cluster_w_s, model.cluster_wsum_s,
                    model.nbr_ptr_s, model.nbr_idx_s, self.cluster_rest_centre)
        m = model.m_s
        self.body_rest_centre[:] = (np.add.reduceat(m[:, None] * self.x_rest, model.body_ptr_s[:-1],
                                                    axis=0) / model.body_mass[:, None])
        np.subtract(self.x_rest, self.body_rest_centre[model.body_s], out=self.rest_rel)

    # ------------------------------------------------------------ the flow
    def velocities(self, work) -> None:
        model, s = self.model, self.settings
        w, ptr, idx = model.cluster_w_s, model.nbr_ptr_s, model.nbr_idx_s
        radii = model.radii_s
        SMm = SM.ellipsoid_moments
        self.launch(SMm, work.q, self.q_rest, radii, w, self.plastic, self.moments_now)
        self.launch(SMm, self.q_rest, self.q_rest, radii, w, self.plastic, self.moments_rest)
        self.launch(SMm, self.q_rest, self.q_rest0, radii, w, self.plastic, self.moments_orig)
        self.launch(P.cluster_strains, work.x, self.x_rest, self.moments_now, self.moments_rest, w,
                    model.cluster_wsum_s, ptr, idx, self.plastic, self.strain, self.volume_now)
        # permanent strain: the flowed rest shape against the original one
        self.launch(P.cluster_strains, self.x_rest, self.x_rest0, self.moments_orig,
                    self.moments_base, w, model.cluster_wsum_s, ptr, idx, self.plastic,
                    self.permanent, self.volume)
        # the body's rigid pose now against its flowed rest shape (warm start: the soft fit's)
        self.centre[:] = work.poses.centre
        self.quat[:] = work.poses.quat
        self.launch(SM.rigid_chunk_sums, work.x, work.dp, model.m_s, model.pinned_s, self.rest_rel,
                    model.chunk_start, model.chunk_end, model.chunk_body, self.body_plastic,
                    model.body_mass, SOFT_PIN_WEIGHT, self.centre, self.chunk_sums, False)
        np.multiply(self.moments_now, self.cluster_count, out=self.moments_m)
        self.body_ellipsoids[:] = np.add.reduceat(self.moments_m, self._first,
                                                  axis=0).reshape(-1, 3, 3)
        self.launch(SM.rigid_bodies_solve, self.chunk_sums, model.body_chunk_ptr, self.body_plastic,
                    self.body_ellipsoids, self.centre, self.quat,
                    BODY_ROTATION_ITERATIONS * s.rotation_iterations, True)
        self.x_prev[:] = self.x_rest
        self.q_prev[:] = self.q_rest
        self.launch(P.plastic_flow, work.x, work.q, self.x_rest, self.q_rest, self.strain,
                    self.permanent, ptr, idx, self.plastic, self.yield_strain, self.rate,
                    self.max_strain, model.body_s, self.centre, self.quat, self.body_rest_centre,
                    self.flowed)
        if not self.flowed.any():
            return
        # over the cap after all (neighbours flowed by different fractions): take that part back
        self.launch(SMm, self.q_rest, self.q_rest0, radii, w, self.plastic, self.moments_orig)
        self.launch(P.cluster_strains, self.x_rest, self.x_rest0, self.moments_orig,
                    self.moments_base, w, model.cluster_wsum_s, ptr, idx, self.plastic,
                    self.permanent_after, self.volume)
        self.launch(P.cap_permanent, self.x_rest, self.q_rest, self.x_prev, self.q_prev,
                    self.permanent, self.permanent_after, ptr, idx, self.plastic, self.max_strain)
        self._derive()
