"""Pair contacts of particles: push-out, restitution and friction between particles of
different bodies and within self-colliding soft bodies (:mod:`..contacts`), on the candidates of
:class:`~opd_core.solver.pair_search.PairSearch`.

Each iteration runs ``CONTACT_PASSES`` Jacobi passes with mass splitting: a particle between
several others resolves them all, not their mean (one pass let a fast soft body through a wall
of pinned particles). The velocity pass cuts what the push-out gave beyond the contact's target
speed, on the contacts that pushed. Particles of unpinned rigid bodies are left to
:class:`~.rigid.RigidBodyContacts`.
"""

from __future__ import annotations

import numpy as np

from .. import contacts as C
from .. import supports as S
from ..records import Supports
from .base import Stage

#: Distance, in mean particle bounds, within which a particle touches a surface or another
#: particle for what carries it (.supports).
TOUCH = 0.01
#: Jacobi passes of the particles' pair contacts per iteration.
CONTACT_PASSES = 4
#: A pair contact counts as closed in the velocity pass (its cut and its mass splitting) while
#: its gap at the substep's end is below this fraction of the summed supports.
VELOCITY_CONTACT_TOLERANCE = 0.01


class PairContacts(Stage):
    """See the module docstring."""

    name = "pair_contacts"

    @staticmethod
    def needed(model, settings) -> bool:
        return model.uses_pairs

    @staticmethod
    def workspace_arrays(model, settings) -> set[str]:
        arrays = {"shape", "v_pre"}
        if not model.unpinned_rigid_s.all():
            arrays |= {"shape_prev", "shape_end"}
        return arrays

    def __init__(self, model, settings, work) -> None:
        super().__init__(model, settings, work)
        n, cap = model.particle_count, settings.contact_capacity
        # largest push of each pair contact in the substep's position solve (the velocity
        # pass cuts only contacts that pushed)
        self.seen = np.zeros((n, cap))
        self.counts = np.zeros(n, dtype=np.int64)
        self.correction = np.zeros((n, 3))
        self.depth = np.zeros(n)
        self.v_after = np.zeros((n, 3))
        # what carries each particle (.supports): only where there are static surfaces
        self.carried = model.uses_ground or model.uses_colliders
        if self.carried:
            work.supports = Supports(np.zeros(n, dtype=np.int64), np.zeros((n, 3)))
            self.touch = TOUCH * float(model.bound_s.mean())
            self.rigid_bodies = model.uses_rigid_contacts

    def label(self) -> str:
        return f"{self.name}(friction)" if self.model.uses_friction else self.name

    def project(self, work, iteration: int) -> None:
        p, x, pairs, props = work.p, work.x, work.pairs, work.props
        if self.carried:
            self._find_supports(work)
        for k in range(CONTACT_PASSES):
            self.launch(C.contact_counts, p, pairs, props, 0.0, self.seen, False, self.counts)
            self.launch(C.pair_contacts, p, x, self.correction, pairs, props, self.counts,
                        self.seen, work.shape_prev, work.supports, work.rest_threshold,
                        self.model.uses_friction, work.relax, k == 0, k == 0 and iteration == 0,
                        self.depth)
            self.launch(C.apply_pair_corrections, p, work.dp, self.correction, props.soft, k == 0,
                        work.ground, work.planes, work.qp, self.model.radii_s)

    def velocities(self, work) -> None:
        # the push-out of particles gives no speed (before the rigid bodies' pass, which then
        # sees the particles' final velocities)
        pairs, props = work.pairs, work.props
        self.v_after[:] = work.v
        self.launch(C.contact_counts, work.x, pairs, props, VELOCITY_CONTACT_TOLERANCE, self.seen, True,
                         self.counts)
        self.launch(C.pair_velocities, work.x, work.v_pre, self.v_after, pairs, props, self.counts,
                    self.seen, work.shape, work.shape_end, work.supports, work.inv_h,
                    work.rest_speed, VELOCITY_CONTACT_TOLERANCE, work.v)

    def _find_supports(self, work) -> None:
        """Each particle's level in the stacks on the static surfaces, at p (.supports)."""
        model = self.model
        self.launch(S.static_supports, work.p, work.qp, model.radii_s, work.ground, work.planes,
                    self.touch, work.supports)
        if self.rigid_bodies:
            self.launch(S.rigid_supports, model.body_ptr_s, model.body_unpinned_rigid,
                        work.supports)
        for below in range(S.MAX_LEVELS - 1):
            if self.launch(S.stack_supports, work.p, work.pairs, model.body_s, self.touch, below,
                           work.supports) == 0:
                break
            if self.rigid_bodies:
                self.launch(S.rigid_supports, model.body_ptr_s, model.body_unpinned_rigid,
                            work.supports)

    def max_penetration(self) -> float:
        return float(self.depth.max())
