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
from .base import Stage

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
            arrays.add("turning_shapes")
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

    def label(self) -> str:
        return f"{self.name}(friction)" if self.model.uses_friction else self.name

    def project(self, work, iteration: int) -> None:
        p, x, pairs, props = work.p, work.x, work.pairs, work.props
        for k in range(CONTACT_PASSES):
            self.launch(C.contact_counts, p, pairs, props, 0.0, self.seen, False, self.counts)
            self.launch(C.pair_contacts, p, x, self.correction, pairs, props, self.counts, self.seen,
                            work.shape_prev, work.rest_threshold, self.model.uses_friction,
                            work.relax, k == 0, k == 0 and iteration == 0, self.depth)
            self.launch(C.apply_pair_corrections, p, work.dp, self.correction, props.soft, k == 0)

    def velocities(self, work) -> None:
        # the push-out of particles gives no speed (before the rigid bodies' pass, which then
        # sees the particles' final velocities)
        pairs, props = work.pairs, work.props
        self.v_after[:] = work.v
        self.launch(C.contact_counts, work.x, pairs, props, VELOCITY_CONTACT_TOLERANCE, self.seen, True,
                         self.counts)
        self.launch(C.pair_velocities, work.x, work.v_pre, self.v_after, pairs, props, self.counts, self.seen,
                          work.shape, work.shape_end, work.inv_h, work.rest_speed,
                          VELOCITY_CONTACT_TOLERANCE, work.v)

    def max_penetration(self) -> float:
        return float(self.depth.max())
