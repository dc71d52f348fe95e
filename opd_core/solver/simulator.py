"""The step driver: one frame = substeps × iterations, with only the stages the model uses.

The outer loops stay in Python (as in umap): each stage is its own module-level numba kernel,
compiled lazily on its first call and cached on disk, so a scene without ground, contacts,
friction, damping or pins neither runs nor compiles those kernels (:meth:`Simulator.compile`
reports the JIT time; ``bench/bench_step.py`` measures the saving).

One substep of length h:

1. predict: v += h g, p = x + h v + the centripetal term of the body's spin, q_p = exp(ω h) q
   (|ω|h clamped); pins to their targets;
2. contacts of the substep: support shape matrices, spatial hash + narrow phase (speculative);
   each particle's contact plane on the static mesh colliders (:mod:`.colliders`);
3. ``iterations`` times: soft shape matching (local clusters and the whole-body fit → gathered
   XPBD goals), ground and collider contacts and friction of particles, pair contacts and
   friction of particles (``CONTACT_PASSES`` Jacobi passes with mass splitting), then the rigid
   fit of every rigid body and, for unpinned ones, their contacts as bodies
   (:mod:`.rigid_contacts`: Jacobi passes, the rigid particles moved to their poses between
   passes, soft partners pushed back by the opposite impulse, then shock propagation up
   stacks);
4. v = (p − x)/h, ω from the shortest arc, x = p; velocity passes: ground and collider
   restitution of particles, pair push-outs of particles give no speed, the rigid bodies'
   sequential impulses (restitution, Coulomb friction; Gauss–Seidel over all bodies, then
   shock propagation); PBD damping of non-rigid
   motion about the substep's midpoints;
5. stability guard (outside fastmath): NaN, Inf or |v| > max_speed stops the frame with a
   :class:`~opd_core.errors.StabilityError`; the state passed in is then left as it was.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numba
import numpy as np

from ..errors import StabilityError
from ..quaternion import quat_conjugate_np
from . import colliders as CO
from . import contacts as C
from . import integrate as I
from . import rigid_contacts as RC
from . import shape_matching as SM
from .model import HEAVY, Model

#: Models smaller than this run single-threaded (see :meth:`Simulator.step`).
SERIAL_BELOW = 16384
#: Fraction of an old self-contact overlap pushed out per ``SELF_RELAX_STEP`` of simulated time
#: (see contacts.pair_contacts); a substep h pushes 1 − (1 − SELF_RELAX)^(h / SELF_RELAX_STEP),
#: a rate, so the motion converges as substeps shrink (a fixed fraction per substep did not).
SELF_RELAX = 0.05
SELF_RELAX_STEP = 1.0 / 288.0
#: Same-body pairs closer at rest than this × their bounding radii never self-collide.
SELF_EXCLUSION = 2.0
#: Skin of the self-contact Verlet lists in mean particle bounds: they are rebuilt when a
#: particle strays half of it from its body's rigid motion.
SELF_SKIN = 1.0
#: Room in a particle's self-contact list (more: the grid is scanned instead).
SELF_LIST_CAPACITY = 32
#: Lists that lasted fewer substeps than this make the next ones wait SELF_LIST_HOLD substeps
#: (doubling while it repeats) with direct grid scans.
SELF_LIST_MIN_AGE = 3
SELF_LIST_HOLD = 4
#: Weight (× the body's mass) of a pinned particle in the whole-body fit of a soft body: the
#: goal pivots about the pins (1e6 like rigid contacts would cost 6 digits of the fit).
SOFT_PIN_WEIGHT = 1.0e3
#: Weight (× the body's mass) of a contact in a rigid body's velocity refit after the ground
#: restitution pass: large enough to meet the contact velocities, small enough to keep digits.
VELOCITY_FIT_WEIGHT = 1.0e3
#: Weight of the whole-body goal in a soft particle's goal (the rest: its local clusters).
BODY_GOAL_WEIGHT = 0.2
#: Rotation-extraction sweeps of a soft body's whole-body fit, × ``rotation_iterations``: its
#: warm start (the first particle's orientation) can be far from a bent body's best rotation,
#: and one fit per body per iteration is cheap.
BODY_ROTATION_ITERATIONS = 8
#: Sequential-impulse sweeps over the rigid bodies' contacts in the velocity pass
#: (rigid_contacts.rigid_body_velocities, Gauss–Seidel over all bodies): a box resting on its
#: face keeps 1e-10 m/s (8: 1e-6, enough to creep 20 µm in 2 s), and a face landing flat
#: shares its impact.
RIGID_VELOCITY_SWEEPS = 16
#: Sweeps of the shock propagation through stacks of rigid bodies, per level, in the position
#: and the velocity passes (rigid_contacts.rigid_shock_positions, rigid_body_velocities).
SHOCK_SWEEPS = 4
#: Jacobi passes over a rigid body's contacts per iteration (rigid_contacts.rigid_body_contacts;
#: the rigid particles follow their bodies between passes).
RIGID_POSITION_SWEEPS = 4
#: Jacobi passes of the particles' pair contacts per iteration (contacts.pair_contacts): a
#: particle between several others resolves them all, not their mean (one pass let a soft
#: bullet at 20 m/s through a wall of pinned particles and Ducks into each other).
CONTACT_PASSES = 4
#: A pair contact counts as closed in the velocity pass (its cut and its mass splitting) while
#: its gap at the substep's end is below this fraction of the summed supports.
VELOCITY_CONTACT_TOLERANCE = 0.01
from .settings import SolverSettings, compliance_ratio, damping_per_substep
from .state import State


def self_relax_per_substep(h: float) -> float:
    """Fraction of an old self-contact overlap pushed out in one substep of length h."""
    return 1.0 - (1.0 - SELF_RELAX) ** (h / SELF_RELAX_STEP)


@dataclass
class StepStats:
    """What one frame did: for progress bars, reports and the tests.

    ``max_penetration`` is the deepest contact seen in the last iteration (m),
    ``shape_residual`` the RMS distance of soft particles to their mean goal (m), energies in J
    (kinetic: translational ½ m v²; potential: −m g·x), ``guard_events`` notes such as dropped
    contacts.
    """

    max_speed: float = 0.0
    max_penetration: float = 0.0
    shape_residual: float = 0.0
    kinetic_energy: float = 0.0
    potential_energy: float = 0.0
    guard_events: list = field(default_factory=list)


class Simulator:
    """Advances a :class:`State` of a :class:`Model`; see the module docstring."""

    def __init__(self, model: Model, settings: SolverSettings | None = None):
        self.model = model
        self.settings = settings or model.settings
        n = model.particle_count
        s = self.settings
        self.h = 1.0 / (s.fps * s.substeps)
        self.beta_s = np.array([compliance_ratio(k, self.h, t) for k, t in
                                zip(model.stiffness_s, model.body_reference_step[model.body_s])]) if n else np.zeros(0)
        self.damping_factor = np.array(
            [0.0 if r else damping_per_substep(d, self.h, t, k) for d, r, t, k in
             zip(model.body_damping, model.body_rigid, model.body_reference_step,
                 model.body_stiffness)])
        self.uses_damping = bool(np.any(self.damping_factor > 0.0))
        g = np.asarray(s.gravity, dtype=np.float64)
        self.rest_threshold = 2.0 * float(np.linalg.norm(g)) * self.h * self.h
        self.self_relax = self_relax_per_substep(self.h)
        self.rest_speed = 2.0 * float(np.linalg.norm(g)) * self.h
        # buffers (solver order)
        z = np.zeros
        self.x, self.v, self.q, self.omega = z((n, 3)), z((n, 3)), z((n, 4)), z((n, 3))
        self.p, self.qp = z((n, 3)), z((n, 4))
        self.dp = z((n, 3))
        self.moments = z((n, 9)) if model.uses_soft else z((0, 9))
        if model.uses_soft:
            self.moments_m = z((n, 9))
            self._cluster_count = (np.diff(model.nbr_ptr_s) + 1.0)[:, None]
            self.soft_ellipsoids = z((model.body_count, 3, 3))
        self.depth_ground, self.depth_pairs = z(n), z(n)
        self.depth_colliders = z(n)
        self.push_ground, self.push_colliders = z(n), z(n)
        # largest push of each particle over the substep's iterations: the velocity pass acts
        # on the contacts that pushed (one whose old overlap the shape matching opens faster
        # than it relaxes gets none: its speed is not the push-out's); with one iteration the
        # same array as the iteration's push
        if self.settings.iterations > 1:
            self.seen_ground, self.seen_colliders = z(n), z(n)
        else:
            self.seen_ground, self.seen_colliders = self.push_ground, self.push_colliders
        self.residual = z(n)
        if model.uses_soft:
            self.centre, self.rot, self.quat = z((n, 3)), z((n, 9)), z((n, 4))
            self.lam = z((n, 3))
            self.body_soft = ~model.body_rigid
        if (model.uses_ground or model.uses_pairs or model.uses_colliders or self.uses_damping
                or model.uses_soft):
            self.shape = z((n, 6))
        # the shapes of a substep ago and at the substep's end, for the contacts of particles
        # that turn on their own (soft ones, pinned rigid bodies'; see contacts.plane_push and
        # ground_restitution); unpinned rigid bodies meet contacts as bodies
        self.uses_turning = bool((model.uses_ground or model.uses_pairs or model.uses_colliders)
                                 and not model.planar_s.all())
        if self.uses_turning:
            self.shape_prev, self.shape_end = z((n, 6)), z((n, 6))
        elif hasattr(self, "shape"):
            self.shape_prev = self.shape_end = self.shape  # no particle of these contacts turns
        # per body: rotate in the prediction (see integrate.predict) about centre at spin
        self.spin_on = ~model.body_pinned
        self.spin_centre, self.spin = z((model.body_count, 3)), z((model.body_count, 3))
        if model.uses_soft:
            self.spin_sums = z((model.chunk_start.shape[0], 16))
            self.spin_motion = z((model.body_count, 9))
            self.spin_soft = ~model.body_rigid & ~model.body_pinned
        if model.uses_pairs:
            cap = s.contact_capacity
            self.cand_j = np.zeros((n, cap), dtype=np.int64)
            # the particles' face normals in world space (contacts.face_blend); one row when unused
            self.face_n = z((n if model.uses_face_normals else 1, 3))
            self.cand_n = z((n, cap, 3))
            self.cand_h = z((n, cap))
            self.cand_gap = z((n, cap))
            # largest push of each pair contact in the substep's position solve (the velocity
            # pass cuts only contacts that pushed)
            self.cand_seen = z((n, cap))
            self.cand_keep = np.zeros((n, cap), dtype=np.bool_)
            self.cand_count = np.zeros(n, dtype=np.int64)
            self.contact_count = np.zeros(n, dtype=np.int64)
            self.pair_dp = z((n, 3))
            # Verlet lists of the self contacts (see _find_pairs)
            self.self_skin = SELF_SKIN * float(model.bound_s.mean())
            rows = n if model.uses_self_collision else 0
            self.self_j = np.zeros((rows, SELF_LIST_CAPACITY), dtype=np.int32)
            self.self_count = np.zeros(n, dtype=np.int64)
            self.self_overflow = np.zeros(n, dtype=np.int64)
            self.list_x = z((n, 3))
            self.motion_sums = z((model.body_count, 15))
            self.deviation = z(n)
            self._lists_valid = False
            self._list_age = 0
            self._list_wait = 0
            self._list_hold = SELF_LIST_HOLD
            self.overflow = np.zeros(n, dtype=np.int64)
            table = 1 << max(4, int(math.ceil(math.log2(2 * n))))
            self.grid_mask = table - 1
            self.grid_starts = np.zeros(table + 1, dtype=np.int64)
            self.grid_cells = np.zeros((n, 3), dtype=np.int64)
            self.grid_keys = np.zeros(n, dtype=np.int64)
            self.grid_order = np.zeros(n, dtype=np.int64)
            self.contact_margin = 0.1 * float(model.bound_s.mean())
            self.active = np.zeros(n, dtype=np.bool_)
            self.body_boxes = np.zeros((model.body_count, 6))
        nb = model.body_count
        self.body_centre, self.body_quat = z((nb, 3)), z((nb, 4))
        self.body_quat[:, 0] = 1.0
        self.chunk_sums = z((model.chunk_start.shape[0], SM.NSUM))
        if self.uses_damping:
            self.damp_sums = z((model.chunk_start.shape[0], 16))
            self.body_motion = z((nb, 9))
            self.damp_active = self.damping_factor > 0.0
            self.x_mid = z((n, 3))
        if model.uses_pairs:
            self.v_other = z((n, 3))
        if model.uses_colliders:
            self.collider_plane = z((n, 4))
            self.collider_mu = z((n, 2))
            self.collider_margin = 0.1 * float(model.bound_s.mean())
        if model.uses_ground:
            self.ground_n = tuple(float(c) for c in model.ground.normal)
        if model.uses_ground or model.uses_colliders or model.uses_rigid_contacts or model.uses_pairs:
            self.v_pre = z((n, 3))
        if model.uses_ground or model.uses_colliders:
            self.rest_flag = np.zeros(n, dtype=np.bool_)
            self.refit_sums = z((model.chunk_start.shape[0], 16))
            self.refit_motion = z((nb, 9))
        if model.uses_rigid_contacts:
            rows = RC.PAIR_ROW + (s.contact_capacity if model.uses_pairs else 0)
            self.contact_lam, self.contact_scratch = z((n, rows)), z((n, rows))
            self.impulses = z((n, rows, 4))
            self.active_rows = np.zeros(n * rows, dtype=np.int64)
            self.soft_push = z((nb, 6))
            # impulses of the rigid bodies' contacts with soft particles, per iteration
            self._soft_partners = model.uses_pairs and model.uses_soft
            self.row_impulse = z((n, rows, 3))
            self.near = np.zeros(n, dtype=np.int64)
            self.near_count = np.zeros(nb, dtype=np.int64)
            self.near_margin = 0.1 * float(model.bound_s.mean())
            self.depth_rigid = z(n)
            self.x0 = z((n, 3))
            self.t0, self.q0 = z((nb, 3)), z((nb, 4))
            self.pre_v, self.pre_w = z((nb, 3)), z((nb, 3))
            self.body_vel = z((nb, 6))
            self.row_count = np.zeros(nb, dtype=np.int64)
            self.levels = np.full(nb, -1, dtype=np.int64)
            self.touched = np.zeros(nb, dtype=np.bool_)
            self.no_planes = z((0, 4))
            self.no_plane_mu = z((0, 2))
            self.no_cand_j = np.zeros((0, 1), dtype=np.int64)
            self.no_cand_n = z((0, 1, 3))
            self.no_cand_h = z((0, 1))
            self.no_cand_count = np.zeros(0, dtype=np.int64)
        self._q_rest_conj_first = quat_conjugate_np(model.q_rest_s[model.body_ptr_s[:-1]])

    # ------------------------------------------------------------------ public
    def stages(self) -> dict[str, bool]:
        out = self.model.stages()
        out["damping"] = self.uses_damping
        return out

    def compile(self) -> float:
        """JIT (or load from the cache) the kernels of the stages this model uses; seconds."""
        t0 = time.perf_counter()
        state = State.rest(self.model)
        self._load(state)
        self._substep(state.time, 0)
        I.first_unstable(self.x, self.v, self.q, self.settings.max_speed)
        I.frame_energies(self.x, self.v, self.model.m_s, *self.settings.gravity)
        return time.perf_counter() - t0

    def step(self, state: State, frame: int = 0) -> StepStats:
        """Advance ``state`` in place by one frame; raises StabilityError (state unchanged).

        Models with fewer than ``SERIAL_BELOW`` particles run their kernels on one thread: waking
        the worker threads costs more than the work, and results are the same bits either way.
        """
        if self.model.particle_count >= SERIAL_BELOW:
            return self._step(state, frame)
        threads = numba.get_num_threads()
        numba.set_num_threads(1)
        try:
            return self._step(state, frame)
        finally:
            numba.set_num_threads(threads)

    def _step(self, state: State, frame: int) -> StepStats:
        self._load(state)
        s = self.settings
        stats = StepStats()
        lost = 0
        for sub in range(s.substeps):
            lost += self._substep(state.time + sub * self.h, sub)
            bad = I.first_unstable(self.x, self.v, self.q, s.max_speed)
            if bad >= 0:
                self._raise_unstable(bad, frame, sub)
        if lost:
            stats.guard_events.append(
                f"frame {frame}: {lost} particle contacts were dropped (more than "
                f"contact_capacity = {s.contact_capacity} per particle); raise contact_capacity")
        model = self.model
        I.gather_state(self.x, self.v, self.q, self.omega, model.inv_perm,
                       state.x, state.v, state.q, state.omega)
        state.time += s.substeps * self.h
        vmax2, kinetic, potential = I.frame_energies(self.x, self.v, model.m_s, *s.gravity)
        stats.max_speed = math.sqrt(vmax2)
        stats.kinetic_energy = kinetic
        stats.potential_energy = potential
        stats.max_penetration = float(max(self.depth_ground.max(), self.depth_pairs.max(),
                                          self.depth_colliders.max()))
        if model.uses_rigid_contacts:
            stats.max_penetration = max(stats.max_penetration, float(self.depth_rigid.max()))
        if model.uses_soft:
            r = self.residual[model.soft_s]
            stats.shape_residual = float(np.sqrt(np.mean(r * r)))
        return stats

    # ------------------------------------------------------------------ internals
    def _load(self, state: State) -> None:
        model = self.model
        perm = model.perm
        I.gather_state(state.x, state.v, state.q, state.omega, perm,
                       self.x, self.v, self.q, self.omega)
        self.depth_ground[:] = 0.0
        self.depth_pairs[:] = 0.0
        self.depth_colliders[:] = 0.0
        if model.body_count:
            # body pose T = mass centre (the image of the rest mass centre); the rotation is
            # warm-started from the predicted orientations in every substep
            first = model.body_ptr_s[:-1]
            w = model.m_s
            self.body_centre[:] = np.add.reduceat(w[:, None] * self.x, first, axis=0) / model.body_mass[:, None]
            SM.body_orientations(self.q, model.body_ptr_s, self._q_rest_conj_first, self.body_quat)

    def _rigid_fit(self, p) -> None:
        model = self.model
        SM.rigid_chunk_sums(p, self.dp, model.m_s, model.pinned_s, model.rest_rel_s,
                            model.chunk_start, model.chunk_end, model.chunk_body, model.body_rigid,
                            model.body_mass, HEAVY, self.body_centre, self.chunk_sums, True)
        SM.rigid_bodies_solve(self.chunk_sums, model.body_chunk_ptr, model.body_rigid,
                              model.body_ellipsoids, self.body_centre, self.body_quat,
                              self.settings.rotation_iterations, False)

    def _substep(self, t0: float, sub: int) -> int:
        model, s, h = self.model, self.settings, self.h
        gx, gy, gz = s.gravity
        x, v, q, omega, p, qp = self.x, self.v, self.q, self.omega, self.p, self.qp
        contacts = model.uses_ground or model.uses_pairs or model.uses_colliders
        if contacts or self.uses_damping or model.uses_soft:
            I.shape_matrices(q, model.radii_s, self.shape)
        if self.uses_turning:
            I.previous_shape_matrices(q, omega, model.radii_s, h, self.shape_prev)
        if model.uses_face_normals:
            I.face_normals(q, model.face_normal_s, self.face_n)
        self._body_spin()
        if model.uses_rigid_contacts:
            self.x0[:] = x
            self.t0[:] = self.body_centre
            SM.body_orientations(q, model.body_ptr_s, self._q_rest_conj_first, self.q0)
            self.depth_rigid[:] = 0.0
            self.soft_push[:] = 0.0
        I.predict(x, v, q, omega, model.inv_m_s, gx, gy, gz, h, s.max_rotation, p, qp,
                  model.body_s, self.spin_on, self.spin_centre, self.spin)
        if model.uses_pins:
            for _k, idx, target in model.pin_groups:
                if target is not None:
                    p[idx] = np.asarray(target(t0 + h), dtype=np.float64).reshape(-1, 3)
        if model.uses_rigid_contacts:
            # each body's velocity before the solve (gravity included): its momentum over its
            # mass (exact for the chord velocities of a rigid motion, where one particle's
            # v − ω × r is not) and its particles' common spin
            first = model.body_ptr_s[:-1]
            self.pre_w[:] = omega[first]
            self.pre_v[:] = np.add.reduceat(model.m_s[:, None] * v, first, axis=0) / model.body_mass[:, None]
        lost = 0
        if model.uses_pairs:
            lost = self._find_pairs()
        if model.uses_colliders:
            grid = model.collider_grid
            CO.collider_planes(x, p, model.inv_m_s, model.bound_s, self.collider_margin,
                               grid["tris"], grid["normals"], grid["mu_s"], grid["mu_k"],
                               grid["inv_cell"], grid["mask"], grid["starts"], grid["entries"],
                               self.collider_plane, self.collider_mu)
        if model.uses_rigid_contacts:
            # the rigid particles that can touch something this substep (their λ rows reset)
            use_g, nx, ny, nz, height = self._plane_args()[:5]
            RC.rigid_contact_candidates(x, v, self.shape, model.body_ptr_s, model.body_planar,
                                        use_g, nx, ny, nz, height,
                                        self.collider_plane if model.uses_colliders else self.no_planes,
                                        self.cand_count if model.uses_pairs else self.no_cand_count,
                                        h, self.near_margin, self.near, self.near_count,
                                        self.contact_lam)
        if model.uses_soft:
            self.lam[:] = 0.0
        if s.iterations > 1:
            self.seen_ground[:] = 0.0
            self.seen_colliders[:] = 0.0
        if model.body_count:
            # warm start each body's rotation from its predicted orientation exp(ωh)·q: the
            # extraction then only has to find the small residual, and spin is not lost
            SM.body_orientations(qp, model.body_ptr_s, self._q_rest_conj_first, self.body_quat)
        for iteration in range(s.iterations):
            if model.uses_soft:
                SM.ellipsoid_moments(qp, model.q_rest_s, model.radii_s, model.cluster_w_s,
                                     model.soft_s, self.moments)
                SM.cluster_rotations(p, qp, model.q_rest_s, model.x_rest_s, self.moments,
                                     model.cluster_w_s, model.cluster_wsum_s,
                                     model.cluster_rest_centre_s, model.nbr_ptr_s, model.nbr_idx_s,
                                     model.soft_s, s.rotation_iterations, self.centre, self.rot,
                                     self.quat)
                SM.rigid_chunk_sums(p, self.dp, model.m_s, model.pinned_s, model.rest_rel_s,
                                    model.chunk_start, model.chunk_end, model.chunk_body,
                                    self.body_soft, model.body_mass, SOFT_PIN_WEIGHT,
                                    self.body_centre, self.chunk_sums, False)
                # the particles' ellipsoid terms with their current rotations, m_j/5 = (deg_j + 1)
                # × the cluster weight in ``moments``; summed per body in order (deterministic)
                np.multiply(self.moments, self._cluster_count, out=self.moments_m)
                self.soft_ellipsoids[:] = np.add.reduceat(self.moments_m, model.body_ptr_s[:-1],
                                                          axis=0).reshape(-1, 3, 3)
                SM.rigid_bodies_solve(self.chunk_sums, model.body_chunk_ptr, self.body_soft,
                                      self.soft_ellipsoids, self.body_centre, self.body_quat,
                                      BODY_ROTATION_ITERATIONS * s.rotation_iterations, True)
                SM.gather_goals(p, qp, model.q_rest_s, model.x_rest_s, self.centre, self.rot,
                                self.quat, model.cluster_rest_centre_s, model.nbr_ptr_s,
                                model.nbr_idx_s, model.soft_s, model.inv_m_s, self.beta_s,
                                self.lam, self.residual, model.rest_rel_s, model.body_s,
                                self.body_centre, self.body_quat, BODY_GOAL_WEIGHT)
            if contacts:
                self.dp[:] = 0.0
            if model.uses_ground:
                g = model.ground
                nx, ny, nz = self.ground_n
                C.ground_contacts(p, x, self.shape, self.shape_prev, model.inv_m_s, model.soft_s,
                                  model.planar_s, nx, ny, nz, g.height, self.self_relax, self.dp,
                                  self.depth_ground, self.push_ground)
                if s.iterations > 1:  # the velocity pass sees contacts of any iteration
                    np.maximum(self.seen_ground, self.push_ground, out=self.seen_ground)
                if model.uses_friction:
                    C.ground_friction(p, x, self.dp, model.soft_s, self.push_ground, model.mu_s_s,
                                      model.mu_k_s, nx, ny, nz, g.static_friction, g.dynamic_friction)
            if model.uses_colliders:
                CO.collider_contacts(p, x, self.shape, self.shape_prev, model.inv_m_s, model.soft_s,
                                     model.planar_s, self.collider_plane, self.self_relax,
                                     self.dp, self.depth_colliders, self.push_colliders)
                if s.iterations > 1:
                    np.maximum(self.seen_colliders, self.push_colliders, out=self.seen_colliders)
                if model.uses_friction:
                    CO.collider_friction(p, x, self.dp, model.soft_s, self.push_colliders,
                                         model.mu_s_s, model.mu_k_s, self.collider_plane,
                                         self.collider_mu)
            if model.uses_pairs:
                for k in range(CONTACT_PASSES):
                    C.contact_counts(p, self.cand_j, self.cand_n, self.cand_h, self.cand_count,
                                     model.soft_s, model.planar_s, 0.0, self.cand_seen, False,
                                     self.contact_count)
                    C.pair_contacts(p, x, self.pair_dp, self.cand_j, self.cand_n, self.cand_h,
                                    self.cand_count, model.contact_w_s, model.body_s, model.soft_s,
                                    model.bounce_s, model.mu_s_s, model.mu_k_s, self.rest_threshold,
                                    model.uses_friction, self.self_relax, model.planar_s,
                                    self.contact_count, k == 0, self.depth_pairs, self.shape_prev,
                                    self.cand_seen, k == 0 and iteration == 0)
                    C.apply_pair_corrections(p, self.dp, self.pair_dp, model.soft_s, k == 0)
            if model.uses_rigid:
                if not contacts:
                    self.dp[:] = 0.0
                self._rigid_fit(p)
                if model.uses_rigid_contacts:
                    self._rigid_contacts()
                    if self._soft_partners:
                        RC.soft_partner_pushes(p, self.cand_j, self.cand_count, model.soft_s,
                                               model.planar_s, model.contact_w_s,
                                               self.row_impulse)
                SM.rigid_apply(p, qp, model.q_rest_s, model.rest_rel_s, model.body_s,
                               model.rigid_s, self.body_centre, self.body_quat)
        if model.uses_ground or model.uses_colliders or model.uses_rigid_contacts or model.uses_pairs:
            self.v_pre[:] = v
        I.update_velocities(x, v, q, omega, p, qp, 1.0 / h)
        if self.uses_turning:  # (else shape_end is shape, which damping still needs)
            I.shape_matrices(q, model.radii_s, self.shape_end)
        if model.uses_ground or model.uses_colliders:
            self._ground_restitution()
        if model.uses_pairs:
            # the pair push-out of particles gives no speed (before the rigid bodies' pass,
            # which then sees the particles' final velocities)
            self.v_other[:] = v
            C.contact_counts(x, self.cand_j, self.cand_n, self.cand_h, self.cand_count,
                             model.soft_s, model.planar_s, VELOCITY_CONTACT_TOLERANCE,
                             self.cand_seen, True, self.contact_count)
            C.pair_velocities(x, v, self.v_pre, self.v_other, self.cand_j, self.cand_n,
                              self.cand_h, self.cand_count, model.contact_w_s, model.soft_s,
                              model.bounce_s, self.rest_speed, model.planar_s,
                              self.contact_count, self.shape, self.shape_end, 1.0 / h,
                              self.cand_seen, VELOCITY_CONTACT_TOLERANCE, v)
        if model.uses_rigid_contacts:
            self._rigid_contact_velocities()
        if self.uses_damping:
            # about the substep's midpoints: there the chord velocity (p − x)/h of a rigid
            # rotation is exactly a rigid field ω' × r, so damping leaves a spin untouched
            xm = self.x_mid
            np.multiply(v, -0.5 * h, out=xm)
            xm += x
            I.damping_chunk_sums(xm, v, omega, model.m_s, self.shape,
                                 model.chunk_start, model.chunk_end, model.chunk_body,
                                 model.body_ptr_s, self.damp_active, self.damp_sums)
            I.damping_bodies(self.damp_sums, model.body_chunk_ptr, self.damp_active,
                             model.body_ptr_s, xm, self.body_motion)
            I.damping_apply(xm, v, omega, model.body_s, model.inv_m_s, self.body_motion,
                            self.damping_factor)
        return lost

    def _plane_args(self):
        model = self.model
        if model.uses_ground:
            g = model.ground
            return (True, *self.ground_n, g.height, g.static_friction, g.dynamic_friction, g.bounce)
        return (False, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0)

    def _pair_tables(self):
        if self.model.uses_pairs:
            return self.cand_j, self.cand_n, self.cand_h, self.cand_count
        return self.no_cand_j, self.no_cand_n, self.no_cand_h, self.no_cand_count

    def _contact_tables(self):
        model = self.model
        planes = ((self.collider_plane, self.collider_mu) if model.uses_colliders
                  else (self.no_planes, self.no_plane_mu))
        return (*self._plane_args(), *planes, *self._pair_tables())

    def _rigid_contacts(self) -> None:
        """Contacts of the unpinned rigid bodies, at body level (:mod:`.rigid_contacts`)."""
        model = self.model
        tables = self._contact_tables()
        for sweep in range(RIGID_POSITION_SWEEPS):
            RC.rigid_body_contacts(self.t0, self.q0, self.pre_v, self.pre_w, self.shape,
                                   model.body_ptr_s, model.body_planar, model.body_mass,
                                   model.body_inv_inertia, model.rest_rel_s, model.mu_s_s,
                                   model.mu_k_s, model.bounce_s, *tables, model.body_s,
                                   model.soft_s, model.contact_w_s, self.p, self.x, self.v,
                                   self.rest_speed, self.self_relax, self.body_centre,
                                   self.body_quat, self.contact_lam, self.near, self.near_count,
                                   self.contact_scratch, self.row_impulse,
                                   sweep == 0, self.soft_push, self.depth_rigid)
            # the others see this body where it went (Jacobi between bodies, in passes)
            if model.uses_inter_body:
                SM.rigid_apply(self.p, self.qp, model.q_rest_s, model.rest_rel_s, model.body_s,
                               model.planar_s, self.body_centre, self.body_quat)
        if model.uses_inter_body:
            # shock propagation through stacks: bottom up, each body out of the ones below it
            cand_j, _n, _h, cand_count = self._pair_tables()
            top = RC.rigid_levels(model.body_ptr_s, model.body_planar, cand_j, cand_count,
                                  model.body_s, model.soft_s, model.contact_w_s, self.contact_lam,
                                  self.near, self.near_count, self.levels)
            if top > 0:
                RC.rigid_shock_positions(self.shape, model.body_ptr_s, model.body_planar,
                                         model.body_mass, model.body_inv_inertia,
                                         model.rest_rel_s, model.q_rest_s, model.mu_s_s,
                                         model.mu_k_s, model.bounce_s, *tables,
                                         model.body_s, model.soft_s, model.contact_w_s, self.p,
                                         self.qp, self.body_centre, self.body_quat, self.near,
                                         self.near_count, self.levels, top, SHOCK_SWEEPS,
                                         self.depth_rigid)

    def _rigid_contact_velocities(self) -> None:
        model = self.model
        RC.rigid_body_velocities(self.shape, model.body_ptr_s, model.body_planar, model.body_mass,
                                 model.body_inv_inertia, model.rest_rel_s, model.mu_s_s,
                                 model.mu_k_s, model.bounce_s, *self._contact_tables(),
                                 model.body_s, model.soft_s, model.contact_w_s,
                                 self.x, self.v, self.v_pre, self.x0, self.body_centre,
                                 self.body_quat, self.t0, self.pre_v, self.pre_w, 1.0 / self.h,
                                 self.rest_speed, self.contact_lam, RIGID_VELOCITY_SWEEPS,
                                 self.near, self.near_count, self.soft_push, self.active_rows,
                                 self.row_count, self.impulses, self.body_vel, self.touched,
                                 self.levels, SHOCK_SWEEPS if model.uses_inter_body else 0)
        RC.set_body_velocities(self.x, self.v, self.omega, model.body_s, self.touched,
                               self.body_centre, self.body_vel)

    def _body_spin(self) -> None:
        """Centre and angular velocity of each body for the prediction: a rigid body's pose
        centre and spin; a soft body's mass centre and ω = I⁻¹L (as the damping computes them)."""
        model = self.model
        first = model.body_ptr_s[:-1]
        self.spin_centre[:] = self.body_centre
        self.spin[:] = self.omega[first]
        if model.uses_soft:
            I.damping_chunk_sums(self.x, self.v, self.omega, model.m_s, self.shape,
                                 model.chunk_start, model.chunk_end, model.chunk_body,
                                 model.body_ptr_s, self.spin_soft, self.spin_sums)
            I.damping_bodies(self.spin_sums, model.body_chunk_ptr, self.spin_soft,
                             model.body_ptr_s, self.x, self.spin_motion)
            soft = self.spin_soft
            self.spin_centre[soft] = self.spin_motion[soft, 0:3]
            self.spin[soft] = self.spin_motion[soft, 6:9]

    def _ground_restitution(self) -> None:
        """Velocity-level restitution of ground contacts; rigid bodies refit their velocity."""
        model = self.model
        flag = self.rest_flag
        if model.uses_ground:
            nx, ny, nz = self.ground_n
            g = model.ground
            C.ground_restitution(self.v, self.v_pre, self.seen_ground, model.bounce_s, model.mu_s_s,
                                 model.mu_k_s, nx, ny, nz, g.bounce, g.static_friction,
                                 g.dynamic_friction, self.rest_speed, self.shape, self.shape_end,
                                 1.0 / self.h, flag)
        else:
            flag[:] = False
        if model.uses_colliders:
            CO.collider_restitution(self.v, self.v_pre, self.seen_colliders, model.bounce_s,
                                    model.mu_s_s, model.mu_k_s, self.collider_plane,
                                    self.collider_mu, self.rest_speed, self.shape,
                                    self.shape_end, 1.0 / self.h, flag)
        if not model.uses_rigid:
            return
        hit = np.logical_or.reduceat(flag, model.body_ptr_s[:-1]) & model.body_rigid
        if not hit.any():
            return
        # the spin terms use the shapes of the substep's start (as the damping does)
        SM.velocity_chunk_sums(self.x, self.v, self.omega, model.m_s, flag, self.shape,
                               model.chunk_start, model.chunk_end, model.chunk_body,
                               model.body_ptr_s, hit, model.body_mass, VELOCITY_FIT_WEIGHT,
                               self.refit_sums)
        I.damping_bodies(self.refit_sums, model.body_chunk_ptr, hit, model.body_ptr_s, self.x,
                         self.refit_motion)
        SM.rigid_velocity_apply(self.x, self.v, self.omega, model.body_s, model.rigid_s, hit,
                                self.refit_motion)

    def _find_pairs(self) -> int:
        """Broad + narrow phase of the substep; returns the number of dropped contacts.

        Only particles that can touch something are searched: those of self-colliding bodies
        and those inside another body's bounding box. The hash cells grow with the largest
        velocity *relative to the mean* (bodies falling together need no larger cells). Self
        contacts come from Verlet lists (:func:`.contacts.self_pair_lists`, see
        :meth:`_use_lists`), rebuilt when a particle has strayed more than half the skin from
        its body's rigid motion; the grid is then built only for rebuilds and for contacts
        between bodies. Both ways give the same candidates.
        """
        model, h = self.model, self.h
        x, v = self.x, self.v
        dev = 0.0
        if model.uses_inter_body:
            dev = math.sqrt(C.max_velocity_deviation(v, model.m_s))
        bound = float(model.bound_s.max())
        reach = 2.0 * bound + 2.0 * dev * h + self.contact_margin
        active = self.active
        if model.body_count <= 64:
            C.body_boxes(x, model.body_ptr_s, reach, self.body_boxes)
            n_active = C.mark_active(x, model.body_s, model.self_collision_s, self.body_boxes, active)
        else:
            active[:] = True
            n_active = model.particle_count
        if n_active == 0:
            self.cand_count[:] = 0
            return 0
        cell = reach
        lists = model.uses_self_collision and self._use_lists()
        rebuild = lists and not self._lists_valid
        if rebuild:
            cell = max(cell, 2.0 * bound + self.contact_margin + self.self_skin)
        scan = model.uses_inter_body or not lists
        if scan or rebuild:
            C.build_grid(x, 1.0 / cell, self.grid_mask, self.grid_cells, self.grid_keys,
                         self.grid_starts, self.grid_order)
        if rebuild:
            C.self_pair_lists(x, model.bound_s, self.grid_cells, self.grid_starts, self.grid_order,
                              self.grid_mask, model.body_s, model.self_collision_s,
                              model.nbr_ptr_s, model.nbr_idx_s, model.x_rest_s, model.inv_m_s,
                              self.contact_margin, self.self_skin, SELF_EXCLUSION, self.self_j,
                              self.self_count, self.self_overflow)
            if self.self_overflow.any():  # too crowded for the lists: scan the grid
                lists, scan = False, True
                self._list_wait = self._list_hold
                self._list_hold = min(2 * self._list_hold, 64 * SELF_LIST_HOLD)
            else:
                self.list_x[:] = x
                self._lists_valid = True
                self._list_age = 0
        C.find_contacts(x, v, self.shape, model.bound_s, self.grid_cells, self.grid_keys,
                        self.grid_starts, self.grid_order, self.grid_mask, model.body_s,
                        model.self_collision_s, active, model.nbr_ptr_s, model.nbr_idx_s,
                        model.x_rest_s, model.inv_m_s, h, self.contact_margin, 4, SELF_EXCLUSION,
                        self.self_j, self.self_count, lists, scan, self.face_n,
                        model.uses_face_normals, self.cand_j,
                        self.cand_n, self.cand_h, self.cand_gap, self.cand_count, self.overflow)
        lost = int(self.overflow.sum())
        if lost:  # a full table dropped pairs: keep only the ones both sides list
            C.mirrored_candidates(self.cand_j, self.cand_count, self.cand_keep)
            C.drop_unmirrored(self.cand_j, self.cand_n, self.cand_h, self.cand_gap,
                              self.cand_count, self.cand_keep, self.overflow)
            lost = int(self.overflow.sum())
        return lost

    def _use_lists(self) -> bool:
        """Whether this substep takes its self contacts from the Verlet lists: while they hold
        (no particle has strayed half the skin from its body's rigid motion), or by rebuilding
        them — unless the last ones lasted only a few substeps (a body deforming fast), then the
        grid is scanned directly for a while (a rebuild costs more than a scan), twice as long
        each time it happens again."""
        if self._lists_valid:
            if self._deformation() <= 0.5 * self.self_skin:
                self._list_age += 1
                return True
            self._lists_valid = False
            if self._list_age < SELF_LIST_MIN_AGE:
                self._list_wait = self._list_hold
                self._list_hold = min(2 * self._list_hold, 64 * SELF_LIST_HOLD)
            else:
                self._list_hold = SELF_LIST_HOLD
        if self._list_wait > 0:
            self._list_wait -= 1
            return False
        return True

    def _deformation(self) -> float:
        """Largest distance of a particle from where its body's best rigid motion since the
        lists were built would have taken it (m). Rigid motions keep all distances, so while
        this stays below half the skin no pair can have come closer by more than the skin."""
        model = self.model
        sums = self.motion_sums
        C.motion_sums(self.x, self.list_x, model.body_ptr_s, sums)
        count = np.diff(model.body_ptr_s)[:, None].astype(np.float64)
        c0, c = sums[:, 0:3] / count, sums[:, 3:6] / count
        cov = sums[:, 6:15].reshape(-1, 3, 3) - count[:, :, None] * c0[:, :, None] * c[:, None, :]
        u, _s, vt = np.linalg.svd(cov)  # Σ d0 dᵀ = U S Vᵀ → R = V Uᵀ (d ≈ R d0), proper
        flip = np.sign(np.linalg.det(np.einsum("bij,bjk->bik", u, vt)))
        u[:, :, 2] *= flip[:, None]
        rot = np.ascontiguousarray(np.einsum("bij,bjk->bki", u, vt))
        C.rigid_deviation(self.x, self.list_x, model.body_s, c, c0, rot, model.self_collision_s,
                          self.deviation)
        worst = math.sqrt(float(self.deviation.max()))
        return worst if math.isfinite(worst) else math.inf

    def _raise_unstable(self, s_idx: int, frame: int, sub: int) -> None:
        k, body, local = self.model.describe_particle(s_idx)
        v = self.v[s_idx]
        finite = bool(np.all(np.isfinite(self.x[s_idx])) and np.all(np.isfinite(v))
                      and np.all(np.isfinite(self.q[s_idx])))
        what = ("became NaN/Inf" if not finite else
                f"reached |v| = {float(np.linalg.norm(v)):.4g} m/s > max_speed = {self.settings.max_speed:g}")
        raise StabilityError(
            f"stability guard: frame {frame}, substep {sub + 1}/{self.settings.substeps}: particle "
            f"{local} of object {k} (body {body}) {what}; the simulation is unstable. Increase "
            f"substeps (now {self.settings.substeps}), lower the stiffness or the initial velocities; "
            f"frames before {frame} are valid",
            frame=frame, body=body, particle=local,
        )
