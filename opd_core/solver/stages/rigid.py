"""Rigid bodies: the whole-body fit, contacts as bodies, and the particles following their
bodies (:mod:`..shape_matching`, :mod:`..rigid_contacts`).

Per iteration, in this order:

1. :class:`RigidFit` — every rigid body's best rigid transform of its particles (one cluster of
   the whole body, exact at any resolution); a pinned body's pins and the contact corrections
   of its particles (``work.dp``) enter as heavy points;
2. :class:`RigidBodyContacts` — unpinned rigid bodies meet the ground, colliders and other
   bodies as bodies: ``RIGID_POSITION_SWEEPS`` Jacobi passes of XPBD contacts (the rigid
   particles moved to their poses between passes when bodies touch each other), soft partners
   pushed by the opposite impulse, then shock propagation up stacks; its velocity pass is the
   sequential-impulse pass (restitution, Coulomb friction, shock propagation);
3. :class:`RigidPoses` — the rigid particles take their bodies' poses.
"""

from __future__ import annotations

import numpy as np

from .. import rigid_contacts as RC
from .. import rigid_velocities as RV
from .. import shape_matching as SM
from ..model import HEAVY
from ..records import ContactRows, SubstepStart, VelocityRows, rigid_bodies
from .base import Stage

#: Jacobi passes over a rigid body's contacts per iteration, at least (the rigid particles follow
#: their bodies between passes) ...
RIGID_POSITION_SWEEPS = 4
#: ... and at most: the passes go on while a body's deepest penetration before a pass is above
#: ``RIGID_SWEEP_TOLERANCE`` × the mean particle bound. A pass removes only part of a
#: penetration (about a quarter for a box resting on a face: the mass is split over its
#: contacts, each with its own lever arm), so a fixed count let a body sink where the sinking
#: per substep, g h², balanced what the passes removed: at one substep per frame (17 mm) a
#: rigid bunny rested 7 mm deep.
MAX_RIGID_POSITION_SWEEPS = 64
RIGID_SWEEP_TOLERANCE = 0.01
#: Sequential-impulse sweeps over the rigid bodies' contacts in the velocity pass (Gauss–Seidel
#: over all bodies), at least: a box resting on its face keeps 1e-10 m/s (8 let it creep), and
#: a face landing flat shares its impact ...
RIGID_VELOCITY_SWEEPS = 16
#: ... and at most, while a sweep still changes a contact's relative velocity by more than
#: ``VELOCITY_SWEEP_TOLERANCE`` × the resting speed 2|g|h (rigid_velocities.rigid_body_velocities).
MAX_RIGID_VELOCITY_SWEEPS = 256
VELOCITY_SWEEP_TOLERANCE = 1.0e-3
#: Sweeps of the shock propagation through stacks of rigid bodies, per level, in the position
#: and the velocity passes (at least, in the velocity pass: see above).
SHOCK_SWEEPS = 4
#: Reach of the touching-particle search beyond twice a particle's motion, in mean bounds.
NEAR_MARGIN = 0.1


class RigidFit(Stage):
    """Step 1 above. It consumes ``work.dp``: the next iteration's contacts start from none."""

    name = "rigid_fit"

    @staticmethod
    def needed(model, settings) -> bool:
        return model.uses_rigid

    def __init__(self, model, settings, work) -> None:
        super().__init__(model, settings, work)
        self.chunk_sums = np.zeros((model.chunk_start.shape[0], SM.NSUM))

    def prepare(self, work) -> None:
        work.dp[:] = 0.0

    def project(self, work, iteration: int) -> None:
        model = self.model
        centre, quat = work.poses
        self.launch(SM.rigid_chunk_sums, work.p, work.dp, model.m_s, model.pinned_s, model.rest_rel_s,
                            model.chunk_start, model.chunk_end, model.chunk_body,
                            model.body_rigid, model.body_mass, HEAVY, centre, self.chunk_sums,
                            True)
        self.launch(SM.rigid_bodies_solve, self.chunk_sums, model.body_chunk_ptr, model.body_rigid,
                              model.body_ellipsoids, centre, quat,
                              self.settings.rotation_iterations, False)
        work.dp[:] = 0.0


class RigidBodyContacts(Stage):
    """Step 2 above (XPBD rigid-body contacts, Müller et al. 2020)."""

    name = "rigid_body_contacts"

    @staticmethod
    def needed(model, settings) -> bool:
        return model.uses_rigid_contacts

    @staticmethod
    def workspace_arrays(model, settings) -> set[str]:
        return {"shape", "v_pre"}

    def __init__(self, model, settings, work) -> None:
        super().__init__(model, settings, work)
        n, nb = model.particle_count, model.body_count
        z = np.zeros
        width = RC.PAIR_ROW + (settings.contact_capacity if model.uses_pairs else 0)
        self.bodies = rigid_bodies(model)
        self.rows = ContactRows(z((n, width)), z((n, width)), np.zeros(n, dtype=np.int64),
                                np.zeros(nb, dtype=np.int64), z((n, width, 3)), z((nb, 6)), z(n),
                                z(nb), np.ones((n, width)))
        self.sweep_tolerance = RIGID_SWEEP_TOLERANCE * float(model.bound_s.mean())
        self.vrows = VelocityRows(np.zeros(n * width, dtype=np.int64),
                                  np.zeros(nb, dtype=np.int64), z((n, width, 4)), z((nb, 6)),
                                  np.zeros(nb, dtype=np.bool_), np.full(nb, -1, dtype=np.int64),
                                  z((n, 3)))
        self.start = SubstepStart(z((n, 3)), z((nb, 3)), z((nb, 4)), z((nb, 3)), z((nb, 3)))
        self.margin = NEAR_MARGIN * float(model.bound_s.mean())
        # soft particles the bodies touch are pushed by the opposite impulse
        self.soft_partners = model.uses_pairs and model.uses_soft
        self.inter_body = model.uses_inter_body

    def prepare(self, work) -> None:
        model, start = self.model, self.start
        start.x[:] = work.x
        start.centre[:] = work.poses.centre
        work.body_orientations(work.q, start.quat)
        self.rows.depth[:] = 0.0
        self.rows.soft_push[:] = 0.0
        # each body's velocity before the solve (gravity included): its momentum over its mass
        # (exact for the chord velocities of a rigid motion, where one particle's v − ω × r is
        # not) and its particles' common spin
        first = model.body_ptr_s[:-1]
        start.spin[:] = work.omega[first]
        start.velocity[:] = (np.add.reduceat(model.m_s[:, None] * work.v, first, axis=0)
                             / model.body_mass[:, None])
        # the rigid particles that can touch something this substep (their λ rows reset)
        self.launch(RC.rigid_contact_candidates, work.x, work.v, work.shape, self.bodies, work.ground,
                                    work.planes, work.pairs, work.h, self.margin, self.rows)

    def project(self, work, iteration: int) -> None:
        model = self.model
        p, qp, poses = work.p, work.qp, work.poses
        for sweep in range(MAX_RIGID_POSITION_SWEEPS):
            self.launch(RC.rigid_body_contacts, self.bodies, work.props, work.ground, work.planes,
                        work.pairs, self.start, work.shape, p, work.x, work.v, poses, self.rows,
                        work.supports, work.rest_speed, work.relax, sweep == 0)
            # the others see this body where it went (Jacobi between bodies, in passes)
            if self.inter_body:
                self.launch(SM.rigid_apply, p, qp, model.q_rest_s, model.rest_rel_s, model.body_s,
                            model.unpinned_rigid_s, poses.centre, poses.quat)
            if (sweep + 1 >= RIGID_POSITION_SWEEPS
                    and not self.rows.body_depth.max() > self.sweep_tolerance):
                break
        if self.inter_body:
            # shock propagation through stacks: bottom up, each body out of the ones below it
            top = self.launch(RC.rigid_levels, self.bodies, work.props, work.pairs, self.rows,
                                  self.vrows.levels)
            if top > 0:
                self.launch(RC.rigid_shock_positions, self.bodies, work.props, work.ground, work.planes,
                                         work.pairs, work.shape, p, qp, poses, self.rows,
                                         self.vrows.levels, top, SHOCK_SWEEPS)
        if self.soft_partners:
            self.launch(RC.soft_partner_pushes, p, qp, model.radii_s, work.pairs, work.props,
                        self.rows.impulse, work.ground, work.planes)

    def velocities(self, work) -> None:
        self.launch(RV.rigid_body_velocities, self.bodies, work.props, work.ground, work.planes,
                    work.pairs, self.start, work.shape, work.x, work.v, work.v_pre, work.poses,
                    self.rows, self.vrows, work.inv_h, work.rest_speed, RIGID_VELOCITY_SWEEPS,
                    MAX_RIGID_VELOCITY_SWEEPS, VELOCITY_SWEEP_TOLERANCE * work.rest_speed,
                    SHOCK_SWEEPS if self.inter_body else 0)
        self.launch(RV.set_body_velocities, work.x, work.v, work.omega, self.model.body_s,
                    self.vrows.touched, work.poses.centre, self.vrows.velocity)

    def max_penetration(self) -> float:
        return float(self.rows.depth.max())


class RigidPoses(Stage):
    """Step 3 above: p_i = T + R r̄_i and q_i = q_body q̄_i for the rigid particles."""

    name = "rigid_poses"

    @staticmethod
    def needed(model, settings) -> bool:
        return model.uses_rigid

    def project(self, work, iteration: int) -> None:
        model = self.model
        self.launch(SM.rigid_apply, work.p, work.qp, model.q_rest_s, model.rest_rel_s, model.body_s,
                       model.rigid_s, work.poses.centre, work.poses.quat)
