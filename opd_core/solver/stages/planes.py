"""Plane contacts of particles: the ground and the mesh colliders (:mod:`..contacts`,
:mod:`..colliders`).

Each substep every particle gets its collider plane (the nearest triangle within its reach);
each iteration pushes particles out of the ground and their planes (soft ones in place, a
pinned rigid body's into ``work.dp`` for its fit) with position-level Coulomb friction; the
velocity pass gives the particles the planes pushed their restitution (no speed from the
push-out) and refits the velocity of the pinned rigid bodies they belong to. Particles of
unpinned rigid bodies are left to :class:`~.rigid.RigidBodyContacts`.
"""

from __future__ import annotations

import numpy as np

from .. import colliders as CO
from .. import contacts as C
from .. import integrate as I
from .. import shape_matching as SM
from .base import Stage

#: Weight (× the body's mass) of a contact in a rigid body's velocity refit after the
#: restitution pass: large enough to meet the contact velocities, small enough to keep digits.
VELOCITY_FIT_WEIGHT = 1.0e3
#: Reach of the collider-plane search beyond a particle's bound and motion, in mean bounds.
COLLIDER_MARGIN = 0.1


class PlaneContacts(Stage):
    """See the module docstring."""

    name = "plane_contacts"

    @staticmethod
    def needed(model, settings) -> bool:
        return model.uses_ground or model.uses_colliders

    @staticmethod
    def workspace_arrays(model, settings) -> set[str]:
        arrays = {"shape", "v_pre"}
        if not model.unpinned_rigid_s.all():
            arrays.add("shape_end")  # the old penetration is measured with ``shape``
        return arrays

    def __init__(self, model, settings, work) -> None:
        super().__init__(model, settings, work)
        n, nb = model.particle_count, model.body_count
        z = np.zeros
        self.ground = model.uses_ground
        self.colliders = model.uses_colliders
        self.friction = model.uses_friction
        self.moving = False
        # penetration and push-out of every particle in the last iteration; the largest push
        # over the substep's iterations ("seen": the velocity pass acts on the contacts that
        # pushed; with one iteration the same array)
        many = settings.iterations > 1
        if self.ground:
            self.ground_depth, self.ground_push = z(n), z(n)
            self.ground_seen = z(n) if many else self.ground_push
        if self.colliders:
            self.collider_depth, self.collider_push = z(n), z(n)
            self.collider_seen = z(n) if many else self.collider_push
            self.collider_margin = COLLIDER_MARGIN * float(model.bound_s.mean())
            work.planes = CO.collider_plane_table(n)
            self.grid = model.collider_grid
            self.moving = model.uses_moving_colliders
            # moving colliders: the triangles at the substep's end, their largest motion in
            # it, and the frame the grid (binned over the whole frame's sweep) was built for
            self.tris_end = np.zeros((0, 9))
            self.reach_extra = 0.0
            if self.moving:
                self.tris_end = np.zeros_like(self.grid.tris)
                self.cell = 1.0 / self.grid.inv_cell
                self.grid_frame = None
        self.rest_flag = np.zeros(n, dtype=np.bool_)
        self.refit_sums = z((model.chunk_start.shape[0], 16))
        self.refit_motion = z((nb, 9))

    def label(self) -> str:
        kinds = [k for k, on in (("ground", self.ground), ("colliders", self.colliders),
                                 ("moving", self.colliders and self.moving),
                                 ("friction", self.friction)) if on]
        return f"{self.name}({', '.join(kinds)})"

    def _collider_triangles(self, t: float) -> np.ndarray:
        """(T, 9) the colliders' triangles at simulated time t."""
        colliders = self.model.colliders
        return CO.triangle_corners(colliders, [c.vertices if c.motion is None else c.motion(t)
                                               for c in colliders])

    def _move_colliders(self, work) -> None:
        """The moving colliders' triangles at the substep's start (into the grid) and end; the
        grid rebuilt once per frame over the triangles' sweep of that frame."""
        t0, t1 = work.time, work.time + work.h
        fps = self.settings.fps
        frame = int(np.floor(t0 * fps + 1e-9))
        if frame != self.grid_frame:
            self.grid = CO.build_triangle_grid(
                self.model.colliders, 0.0, tris=self._collider_triangles(frame / fps),
                swept_to=self._collider_triangles((frame + 1) / fps), cell=self.cell)
            self.grid_frame = frame
        self.grid.tris[:] = self._collider_triangles(t0)
        CO.triangle_normals(self.grid.tris, out=self.grid.normals)
        self.tris_end[:] = self._collider_triangles(t1)
        step = (self.tris_end - self.grid.tris).reshape(-1, 3, 3)
        self.reach_extra = float(np.sqrt((step * step).sum(axis=2).max())) if step.size else 0.0

    def prepare(self, work) -> None:
        model = self.model
        if self.colliders:
            if self.moving:
                self._move_colliders(work)
            self.launch(CO.collider_planes, work.x, work.p, model.inv_m_s, model.bound_s,
                        self.collider_margin + self.reach_extra, self.grid, self.tris_end,
                        work.planes)
        if self.settings.iterations > 1:
            if self.ground:
                self.ground_seen[:] = 0.0
            if self.colliders:
                self.collider_seen[:] = 0.0

    def project(self, work, iteration: int) -> None:
        p, x, dp, props = work.p, work.x, work.dp, work.props
        radii = self.model.radii_s
        many = self.settings.iterations > 1
        if self.ground:
            self.launch(C.ground_contacts, p, x, dp, work.qp, radii, work.shape, props,
                        work.ground, work.relax, self.ground_depth, self.ground_push)
            if many:  # the velocity pass sees contacts of any iteration
                np.maximum(self.ground_seen, self.ground_push, out=self.ground_seen)
            if self.friction:
                self.launch(C.ground_friction, p, x, dp, self.ground_push, props, work.ground)
        if self.colliders:
            self.launch(CO.collider_contacts, p, x, dp, work.qp, radii, work.shape, props,
                        work.planes, work.relax, self.collider_depth, self.collider_push)
            if many:
                np.maximum(self.collider_seen, self.collider_push, out=self.collider_seen)
            if self.friction:
                self.launch(CO.collider_friction, p, x, dp, self.collider_push, props, work.planes)

    def velocities(self, work) -> None:
        """Restitution of the plane contacts; rigid bodies refit their velocity."""
        model = self.model
        flag = self.rest_flag
        v, props = work.v, work.props
        if self.ground:
            self.launch(C.ground_restitution, v, work.v_pre, self.ground_seen, props, work.ground,
                                 work.rest_speed, work.shape, work.shape_end, work.inv_h, flag)
        else:
            flag[:] = False
        if self.colliders:
            self.launch(CO.collider_restitution, v, work.v_pre, self.collider_seen, props, work.planes,
                                    work.rest_speed, work.shape, work.shape_end, work.inv_h, flag)
        if not model.uses_rigid:
            return
        hit = np.logical_or.reduceat(flag, model.body_ptr_s[:-1]) & model.body_rigid
        if not hit.any():
            return
        # the spin terms use the shapes of the substep's start (as the damping does)
        self.launch(SM.velocity_chunk_sums, work.x, v, work.omega, model.m_s, flag, work.shape,
                               model.chunk_start, model.chunk_end, model.chunk_body,
                               model.body_ptr_s, hit, model.body_mass, VELOCITY_FIT_WEIGHT,
                               self.refit_sums)
        self.launch(I.damping_bodies, self.refit_sums, model.body_chunk_ptr, hit, model.body_ptr_s, work.x,
                         self.refit_motion)
        self.launch(SM.rigid_velocity_apply, work.x, v, work.omega, model.body_s, model.rigid_s, hit,
                                self.refit_motion)

    def max_penetration(self) -> float:
        depth = 0.0
        if self.ground:
            depth = max(depth, float(self.ground_depth.max()))
        if self.colliders:
            depth = max(depth, float(self.collider_depth.max()))
        return depth
