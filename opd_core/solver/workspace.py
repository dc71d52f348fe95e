"""The workspace: the arrays the solver's stages share within a step, in solver order.

==================  =========  ========================================================
``x, v``            (N, 3)     positions and velocities at the substep's start (m, m/s)
``q, omega``        (N, 4/3)   orientations (w, x, y, z) and angular velocities (rad/s)
``p, qp``           (N, 3/4)   predicted positions and orientations, moved by the passes
``dp``              (N, 3)     contact corrections of rigid particles, taken into the rigid fit
``shape``           (N, 6)     R diag(a², b², c²) Rᵀ packed, at the substep's start
``shape_prev``      (N, 6)     the same a substep ago (``shape`` where no particle turns)
``shape_end``       (N, 6)     the same at the substep's end (``shape`` where none turns)
``v_pre``           (N, 3)     velocities before the solve (gravity included)
``x_rest, q_rest``  (N, 3/4)   rest positions and orientations the shape matching reads
``cluster_rest_centre, rest_rel``  (N, 3)  cluster rest centres c̄_k, r̄_i = x̄_i − c̄_body
                               (the model's, or the plastic flow's, :mod:`.stages.plasticity`)
``poses``           BodyPoses  each body's mass centre (B, 3) and orientation (B, 4)
``props``           record     per-particle constants of the contacts (records.ParticleProps)
``ground``          record     the ground plane (records.GroundPlane)
``planes``          record     each particle's collider plane of the substep (PlaneTable)
``pairs``           record     each particle's pair candidates of the substep (PairTable)
``supports``        record     what carries each particle (Supports, :mod:`.supports`)
==================  =========  ========================================================

Optional arrays have zero rows unless a stage asks for them
(:meth:`~.stages.base.Stage.workspace_arrays`). Substep constants: ``h`` and ``inv_h`` (s, 1/s),
``time`` (s, at the substep's start), ``rest_speed`` = 2|g|h (a contact approaching slower
rests), ``rest_threshold`` = 2|g|h² (the same as a displacement) and ``relax`` (the fraction of
an old overlap pushed out per substep, :func:`.contacts.self_relax_per_substep`).
"""

from __future__ import annotations

import numpy as np

from ..jit import Launcher
from ..quaternion import quat_conjugate_np
from . import integrate as I
from .contacts import self_relax_per_substep
from .records import BodyPoses, ground_plane, no_pairs, no_planes, no_supports, particle_props
from .shape_matching import body_orientations


class Workspace:
    """See the module docstring."""

    def __init__(self, model, settings, arrays: set[str]) -> None:
        n, nb = model.particle_count, model.body_count
        self.model = model
        self.launch = Launcher()
        self.h = 1.0 / (settings.fps * settings.substeps)
        self.inv_h = 1.0 / self.h
        g = float(np.linalg.norm(np.asarray(settings.gravity, dtype=np.float64)))
        self.rest_threshold = 2.0 * g * self.h * self.h
        self.rest_speed = 2.0 * g * self.h
        self.relax = self_relax_per_substep(self.h)
        self.time = 0.0
        z = np.zeros
        self.x, self.v, self.q, self.omega = z((n, 3)), z((n, 3)), z((n, 4)), z((n, 3))
        self.p, self.qp = z((n, 3)), z((n, 4))
        self.dp = z((n, 3))
        self.uses_shapes = bool({"shape", "shape_prev", "shape_end"} & arrays)
        self.shape = z((n if self.uses_shapes else 0, 6))
        # the shapes of a substep ago (the old overlaps of pairs) and at its end (the rise of a
        # turning particle's support in the velocity passes), for particles that turn on their
        # own; the start's array where no stage asks for them
        self.uses_prev = "shape_prev" in arrays
        self.uses_end = "shape_end" in arrays
        self.shape_prev = z((n, 6)) if self.uses_prev else self.shape
        self.shape_end = z((n, 6)) if self.uses_end else self.shape
        self.uses_v_pre = "v_pre" in arrays
        self.v_pre = z((n if self.uses_v_pre else 0, 3))
        # the soft bodies' rest shape: the model's own arrays unless a stage (plasticity)
        # replaces them with its flowed copies
        self.x_rest, self.q_rest = model.x_rest_s, model.q_rest_s
        self.cluster_rest_centre, self.rest_rel = model.cluster_rest_centre_s, model.rest_rel_s
        self.poses = BodyPoses(z((nb, 3)), z((nb, 4)))
        self.poses.quat[:, 0] = 1.0
        self.props = particle_props(model)
        self.ground = ground_plane(model.ground)
        self.planes = no_planes()
        self.pairs = no_pairs()
        #: what carries each particle (.supports; the pair contacts stage fills it)
        self.supports = no_supports()
        #: pair contacts a full table dropped in this step (the search adds to it)
        self.dropped_contacts = 0
        self._q_rest_conj_first = quat_conjugate_np(model.q_rest_s[model.body_ptr_s[:-1]])
        # m x of the mass centres in :meth:`load`, in buffers of its own (a step allocates nothing)
        self._mass_3 = np.repeat(model.m_s[:, None], 3, axis=1)
        self._weighted_x = z((n, 3))

    def load(self, state) -> None:
        """Copy ``state`` (input order) in; body poses from it (mass centres, orientations)."""
        model = self.model
        self.launch(I.gather_state, state.x, state.v, state.q, state.omega, model.perm,
                       self.x, self.v, self.q, self.omega)
        self.dropped_contacts = 0
        if model.body_count:
            # body pose T = mass centre (the image of the rest mass centre); the rotation is
            # warm-started from the predicted orientations in every substep
            first = model.body_ptr_s[:-1]
            np.multiply(self._mass_3, self.x, out=self._weighted_x)
            self.poses.centre[:] = (np.add.reduceat(self._weighted_x, first, axis=0)
                                    / model.body_mass[:, None])
            self.body_orientations(self.q, self.poses.quat)

    def store(self, state) -> None:
        """Copy the arrays back into ``state`` (input order)."""
        self.launch(I.gather_state, self.x, self.v, self.q, self.omega, self.model.inv_perm,
                       state.x, state.v, state.q, state.omega)

    def body_orientations(self, q, out) -> None:
        """Each body's orientation from its first particle's orientation in ``q`` (B, 4)."""
        self.launch(body_orientations, q, self.model.body_ptr_s, self._q_rest_conj_first, out)

    def begin_substep(self, time: float) -> None:
        """The shapes of the substep's start (and of a substep ago)."""
        self.time = time
        radii = self.model.radii_s
        if self.uses_shapes:
            self.launch(I.shape_matrices, self.q, radii, self.shape)
        if self.uses_prev:
            self.launch(I.previous_shape_matrices, self.q, self.omega, radii, self.h, self.shape_prev)

    def update_velocities(self) -> None:
        """v = (p − x)/h, ω from the shortest arc, x = p, q = normalize(q_p) (step 3 of the
        method), keeping the velocities before it in ``v_pre``; the shapes at the end."""
        if self.uses_v_pre:
            self.v_pre[:] = self.v
        self.launch(I.update_velocities, self.x, self.v, self.q, self.omega, self.p, self.qp, self.inv_h)
        if self.uses_end:
            self.launch(I.shape_matrices, self.q, self.model.radii_s, self.shape_end)
