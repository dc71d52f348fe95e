"""Records that group the kernels' arguments: named tuples of arrays and numbers.

numba passes a ``collections.namedtuple`` to a kernel as one typed value (and caches kernels
that take one), so a contact kernel takes ``ground`` instead of eight floats and ``pairs``
instead of four tables. Every array is in solver order (see :mod:`.model`); an empty table
(zero rows, same dtype and dimensions) stands for a stage the scene does not use, so the
kernels compile once for both cases.

=====================  ===================================================================
``ParticleProps``      per-particle constants the contact kernels read (:func:`particle_props`)
``GroundPlane``        the ground half-space {n·x ≥ height} and its friction and bounce
``PlaneTable``         each particle's collider plane of the substep (:mod:`.colliders`)
``PairTable``          each particle's pair-contact candidates (:mod:`.pair_search`)
``RigidBodies``        the rigid bodies' constants for the body-level contacts
``BodyPoses``          the bodies' poses: mass centre and orientation
``SubstepStart``       positions, poses and velocities at the substep's start (rigid contacts)
``ContactRows``        the rigid contacts' per-row work space (λ, impulses, touching particles)
``VelocityRows``       the rigid velocity pass's work space
``Supports``           what carries each particle: its level in a stack and its direction
=====================  ===================================================================
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np

ParticleProps = namedtuple("ParticleProps", "body inv_m contact_w soft unpinned_rigid mu_s mu_k bounce")
ParticleProps.__doc__ = """Per-particle constants of the contacts (N,): body index, inverse mass (0 =
pinned), contact inverse mass (a rigid particle's is its body's 1/m), soft (stiffness < 1),
unpinned_rigid (a particle of a rigid body without pins: such bodies meet contacts as bodies,
:mod:`.rigid_contacts`, so the particle-level contacts leave them out), Coulomb coefficients and
restitution."""

GroundPlane = namedtuple("GroundPlane", "use nx ny nz height mu_s mu_k bounce")
GroundPlane.__doc__ = """The ground {x : n·x = height} (``use`` False: no ground), its Coulomb
coefficients and restitution (a contact uses the mean of the ground's and the particle's)."""

PlaneTable = namedtuple("PlaneTable", "plane mu motion")
PlaneTable.__doc__ = """Collider plane of each particle this substep: ``plane`` (N, 4) = (n, height),
height NaN where the particle has none, at the substep's end; ``mu`` (N, 2) the collider's
(static, dynamic) friction; ``motion`` (N, 3) the displacement over the substep of the collider
point the particle touches (0 on a still collider: the surface's velocity × h)."""

PairTable = namedtuple("PairTable", "j n h gap count")
PairTable.__doc__ = """Pair-contact candidates of each particle (both sides of every pair): partner
``j`` (N, K), normal ``n`` (N, K, 3) from j to i, summed support distances ``h`` (N, K), the gap
at the substep's start ``gap`` (N, K) and the number of candidates ``count`` (N,)."""

RigidBodies = namedtuple("RigidBodies", "ptr unpinned_rigid mass inv_inertia rest_rel q_rest")
RigidBodies.__doc__ = """Body constants of the rigid contacts: particle range ``ptr`` (B+1,),
``unpinned_rigid`` (B,) the bodies that meet contacts as bodies, mass (B,), rest inverse inertia
(B, 3, 3), each particle's rest offset from its body's mass centre ``rest_rel`` (N, 3) and rest
orientation ``q_rest`` (N, 4)."""

BodyPoses = namedtuple("BodyPoses", "centre quat")
BodyPoses.__doc__ = """Each body's pose: its mass centre T (B, 3) and orientation (B, 4), with
p_i = T + R r̄_i for the particles of a rigid body."""

SubstepStart = namedtuple("SubstepStart", "x centre quat velocity spin")
SubstepStart.__doc__ = """The substep's start for the rigid contacts: particle positions (N, 3), body
poses (B, 3) and (B, 4), and body velocities before the solve, linear (B, 3) and angular (B, 3),
gravity included."""

ContactRows = namedtuple("ContactRows", "lam scratch near near_count impulse soft_push depth body_depth held")
ContactRows.__doc__ = """Work space of the rigid bodies' position passes, R rows per particle (row 0
the ground, 1 its collider plane, 2.. its pair contacts): accumulated normal λ (N, R),
``scratch`` (N, R), the touching particles of each body in its own segment of ``near`` (N,)
with ``near_count`` (B,), the impulse each body took from each soft row ``impulse`` (N, R, 3),
the bodies' displacement from their soft partners ``soft_push`` (B, 6), the deepest
penetration of each particle over the substep ``depth`` (N,) and of each body in the last
pass ``body_depth`` (B,), and how freely each row's soft partner moved in the last pass
``held`` (N, R): below 1 where a static surface held it, and the row then acts as a static
contact in the velocity pass."""

VelocityRows = namedtuple("VelocityRows", "active count impulses velocity touched levels surface")
VelocityRows.__doc__ = """Work space of the rigid velocity pass: the closed contact rows of each body
in its segment of ``active`` (N·R,) with ``count`` (B,), their accumulated impulses (N, R, 4) =
(J_n, J_t), the body velocities (B, 6) = (V, Ω), whether a contact touched each body (B,),
each body's level in its stack (B,) and the velocity (N, 3) of the collider point each particle
touches (0 on still colliders)."""


Supports = namedtuple("Supports", "level normal")
Supports.__doc__ = """What carries each particle (:mod:`.supports`): ``level`` (N,) 0 touching a static
surface, k + 1 resting on a particle of level k, −1 nothing; ``normal`` (N, 3) the direction
its support pushes it (the surface's normal, inherited up a stack)."""


def no_supports() -> "Supports":
    """A :class:`Supports` of zero rows: nothing is carried (no static surfaces)."""
    return Supports(np.zeros(0, dtype=np.int64), np.zeros((0, 3)))


def particle_props(model) -> ParticleProps:
    """The :class:`ParticleProps` of ``model``."""
    return ParticleProps(model.body_s, model.inv_m_s, model.contact_w_s, model.soft_s,
                         model.unpinned_rigid_s, model.mu_s_s, model.mu_k_s, model.bounce_s)


def ground_plane(ground) -> GroundPlane:
    """The :class:`GroundPlane` of a :class:`~.settings.Ground`, or an unused one for None."""
    if ground is None:
        return GroundPlane(False, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0)
    nx, ny, nz = (float(c) for c in ground.normal)
    return GroundPlane(True, nx, ny, nz, float(ground.height), float(ground.static_friction),
                       float(ground.dynamic_friction), float(ground.bounce))


def rigid_bodies(model) -> RigidBodies:
    """The :class:`RigidBodies` of ``model``."""
    return RigidBodies(model.body_ptr_s, model.body_unpinned_rigid, model.body_mass,
                       model.body_inv_inertia, model.rest_rel_s, model.q_rest_s)


def no_planes() -> PlaneTable:
    """A :class:`PlaneTable` of zero rows: no colliders."""
    return PlaneTable(np.zeros((0, 4)), np.zeros((0, 2)), np.zeros((0, 3)))


def no_pairs() -> PairTable:
    """A :class:`PairTable` of zero rows: no pair contacts."""
    return PairTable(np.zeros((0, 1), dtype=np.int64), np.zeros((0, 1, 3)), np.zeros((0, 1)),
                     np.zeros((0, 1)), np.zeros(0, dtype=np.int64))
