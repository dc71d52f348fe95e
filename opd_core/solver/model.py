"""The static model: particles, clusters, bodies, materials, pins and ground, in solver order.

:meth:`Model.build` concatenates the input graphs (already in world space), sorts the particles
of each object by (body, Morton code of the rest position) so that clusters, bodies and hash cells
touch nearby memory (throughput stays flat from 1k to 100k particles), and keeps the permutation.
Public per-particle arrays (``object_of_particle``, ``body_of_particle``) are in *input* order:
object k's particles are ``object_offsets[k]:object_offsets[k+1]`` in its graph's order, and
:class:`~.state.State` uses the same order. Arrays whose name ends in ``_s`` are in solver order
(``perm[s]`` is the input index of solver particle s); only the kernels see them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ..errors import InputError
from ..graph import ParticleGraph
from ..quaternion import quat_to_matrix_np
from .settings import Ground, Material, SolverSettings

#: Weight, in units of the body's mass, of a pinned or touching particle in a rigid body's fit.
HEAVY = 1.0e6
#: Particles per chunk of the deterministic body reductions (fixed: independent of threads).
CHUNK = 512


@dataclass(frozen=True)
class Pin:
    """Pinned particles of one object: infinite mass, at rest or following ``target(t)``.

    ``indices`` are local to the object's graph; ``target`` maps the simulated time t (s, the
    :attr:`State.time` at the end of each substep) to an (P, 3) array of world positions, or is
    None to hold the positions the particles have.
    """

    indices: np.ndarray
    target: Callable[[float], Any] | None = None


@dataclass(frozen=True)
class Goal:
    """Goals of one object: each particle pulled towards ``target(t)``, where the animation
    puts it (:mod:`opd_core.goals`).

    ``weights`` (n,) in 0..1, one per particle of the object's graph (0 = free), or one number
    for all; ``stiffness`` in 0..1 means what a material's does (the same look at any
    substeps, iterations and object size); the spring of a particle has stiffness weight ×
    ``stiffness``, so weight 1 with stiffness 1 follows the target exactly. ``damping`` in
    0..1 removes that part of the velocity relative to the target per reference step (as a
    material's damping does). ``target`` maps the simulated time t (s, :attr:`State.time`) to
    an (n, 3) array of world positions.
    """

    weights: Any
    target: Callable[[float], Any]
    stiffness: float = 0.5
    damping: float = 0.0


def _as_goals(goals: Mapping[int, Any] | None, counts: Sequence[int]) -> dict[int, Goal]:
    from ..validate import in_range

    out: dict[int, Goal] = {}
    for k, goal in (goals or {}).items():
        where = f"goals of object {k}"
        if not isinstance(k, (int, np.integer)) or not 0 <= int(k) < len(counts):
            raise InputError(f"goals: object index {k!r} is not one of 0..{len(counts) - 1}")
        if not isinstance(goal, Goal) or not callable(goal.target):
            raise InputError(f"{where}: give a Goal(weights, target, stiffness, damping)")
        w = np.array(goal.weights, dtype=np.float64).reshape(-1)
        if w.size == 1:
            w = np.full(counts[int(k)], float(w[0]))
        if w.shape != (counts[int(k)],) or not np.all((w >= 0.0) & (w <= 1.0)):
            raise InputError(
                f"{where}: weights must be {counts[int(k)]} numbers in 0..1 (one per particle)")
        stiffness = in_range("goal_stiffness", goal.stiffness, 0.0, 1.0, where)
        damping = in_range("goal_damping", goal.damping, 0.0, 1.0, where)
        out[int(k)] = Goal(w, goal.target, stiffness, damping)
    return out


def _as_break_weights(weights: Mapping[int, Any] | None, counts: Sequence[int]) -> dict[int, np.ndarray]:
    out: dict[int, np.ndarray] = {}
    for k, value in (weights or {}).items():
        if not isinstance(k, (int, np.integer)) or not 0 <= int(k) < len(counts):
            raise InputError(f"break_weights: object index {k!r} is not one of 0..{len(counts) - 1}")
        w = np.array(value, dtype=np.float64).reshape(-1)
        if w.size == 1:
            w = np.full(counts[int(k)], float(w[0]))
        if w.shape != (counts[int(k)],) or not np.all((w >= 0.0) & (w <= 1.0)):
            raise InputError(
                f"break_weights of object {k}: give {counts[int(k)]} numbers in 0..1 (one per "
                f"particle; 0 = unbreakable, 1 = the material's break_strain)")
        out[int(k)] = w
    return out


def _morton(x: np.ndarray) -> np.ndarray:
    """63-bit Morton codes of points (21 bits per axis over their bounding box)."""
    lo = x.min(axis=0)
    span = float(np.max(x.max(axis=0) - lo)) or 1.0
    cells = np.clip(((x - lo) / span * (2**21 - 1)).astype(np.int64), 0, 2**21 - 1)
    code = np.zeros(x.shape[0], dtype=np.int64)
    for bit in range(21):
        for axis in range(3):
            code |= ((cells[:, axis] >> bit) & 1) << (3 * bit + axis)
    return code


def _as_pins(pins: Mapping[int, Any] | None, counts: Sequence[int]) -> dict[int, Pin]:
    out: dict[int, Pin] = {}
    for k, value in (pins or {}).items():
        if not isinstance(k, (int, np.integer)) or not 0 <= int(k) < len(counts):
            raise InputError(f"pins: object index {k!r} is not one of 0..{len(counts) - 1}")
        if isinstance(value, Pin):
            pin = value
        elif isinstance(value, tuple) and len(value) == 2 and callable(value[1]):
            pin = Pin(np.asarray(value[0]), value[1])
        else:
            pin = Pin(np.asarray(value))
        idx = np.asarray(pin.indices)
        if idx.dtype.kind not in "iu" or idx.ndim != 1:
            raise InputError(f"pins of object {k}: indices must be a 1-D integer array")
        if idx.size and (idx.min() < 0 or idx.max() >= counts[int(k)]):
            raise InputError(
                f"pins of object {k}: index outside 0..{counts[int(k)] - 1}; pin particles of "
                f"that object's graph"
            )
        out[int(k)] = Pin(np.unique(idx.astype(np.int64)), pin.target)
    return out


class Model:
    """Static simulation data; build it with :meth:`build`. See the module docstring."""

    # ---------------------------------------------------------------- construction
    @classmethod
    def build(
        cls,
        graphs: Sequence[ParticleGraph] | ParticleGraph,
        materials: Sequence[Material] | Material | None = None,
        settings: SolverSettings | None = None,
        ground: Ground | None = None,
        pins: Mapping[int, Any] | None = None,
        colliders: Sequence[Any] | None = None,
        goals: Mapping[int, Goal] | None = None,
        forces: Sequence[Any] | None = None,
        break_weights: Mapping[int, Any] | None = None,
    ) -> "Model":
        """Build the model of ``graphs`` (world space), one material per graph (or one for all).

        ``pins``: {object index: indices | (indices, target) | :class:`Pin`}. ``colliders``:
        static world-space meshes (:class:`~.colliders.Collider`, or objects with ``vertices``,
        ``faces``, ``static_friction``, ``dynamic_friction`` and optionally ``matrix_world``).
        ``goals``: {object index: :class:`Goal`} (particles pulled towards an animation).
        ``forces``: :class:`~.force_fields.ForceField` objects (wind, point forces).
        ``break_weights``: {object index: (n,) numbers in 0..1 or one number}: how breakable
        each particle is; its break strain is the material's ``break_strain`` / weight (1: the
        material's, 0.5: twice as tough, 0: unbreakable; :mod:`.fracture`).
        """
        if isinstance(graphs, ParticleGraph):
            graphs = [graphs]
        graphs = list(graphs)
        if not graphs:
            raise InputError("Model.build: no graphs given; pass at least one ParticleGraph")
        for k, g in enumerate(graphs):
            if not isinstance(g, ParticleGraph):
                raise InputError(f"Model.build: graph {k} is a {type(g).__name__}, not a ParticleGraph")
        if materials is None:
            materials = Material()
        if isinstance(materials, Material):
            materials = [materials] * len(graphs)
        materials = list(materials)
        if len(materials) != len(graphs):
            raise InputError(
                f"Model.build: {len(materials)} materials for {len(graphs)} graphs; give one "
                f"Material per graph"
            )
        from .colliders import as_collider

        colliders = [as_collider(c, k) for k, c in enumerate(colliders or [])]
        settings = settings or SolverSettings()
        self = cls()
        self.settings = settings
        self.ground = ground
        self.graphs = graphs
        self.materials = materials
        counts = [g.particle_count for g in graphs]
        self.object_offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        n = int(self.object_offsets[-1])
        self.particle_count = n
        self.object_count = len(graphs)
        self.pins = _as_pins(pins, counts)
        self.goals = _as_goals(goals, counts)
        from .force_fields import as_force_fields

        self.forces = as_force_fields(forces)
        self.uses_forces = bool(self.forces)
        self.break_weights = _as_break_weights(break_weights, counts)
        # what :meth:`without_edges` rebuilds the model from (fracture)
        self.colliders_in = colliders

        # ---- input-order concatenation, global body ids
        body_in = []
        body_offset = 0
        self.body_object = []
        for k, g in enumerate(graphs):
            body_in.append(g.body + body_offset)
            self.body_object += [k] * g.body_count
            body_offset += g.body_count
        body_in = np.concatenate(body_in)
        self.body_count = body_offset
        self.body_object = np.asarray(self.body_object, dtype=np.int64)
        self.object_of_particle = np.repeat(np.arange(len(graphs), dtype=np.int64), counts)
        self.body_of_particle = body_in

        # ---- solver order: per object, by (body, Morton code)
        perm = []
        for k, g in enumerate(graphs):
            order = np.lexsort((_morton(g.x), g.body))
            perm.append(order + self.object_offsets[k])
        perm = np.concatenate(perm).astype(np.int64)
        inv = np.empty(n, dtype=np.int64)
        inv[perm] = np.arange(n, dtype=np.int64)
        self.perm, self.inv_perm = perm, inv

        x = np.concatenate([g.x for g in graphs])[perm]
        q = np.concatenate([g.q for g in graphs])[perm]
        radii = np.concatenate([g.radii for g in graphs])[perm]
        m = np.concatenate([g.m for g in graphs])[perm]
        normal = np.concatenate([g.normal for g in graphs])[perm]
        body = body_in[perm]
        obj = self.object_of_particle[perm]
        # neighbours, remapped and sorted per row
        deg_in = np.concatenate([g.degrees() for g in graphs])
        deg = deg_in[perm]
        ptr = np.concatenate([[0], np.cumsum(deg)]).astype(np.int64)
        idx = np.empty(ptr[-1], dtype=np.int64)
        in_ptr = np.concatenate([[0], np.cumsum(deg_in)])
        in_idx = np.concatenate([g.nbr_idx + self.object_offsets[k] for k, g in enumerate(graphs)])
        gather = np.repeat(in_ptr[:-1][perm] - ptr[:-1], deg) + np.arange(ptr[-1], dtype=np.int64)
        idx[:] = inv[in_idx[gather]]
        rows = np.repeat(np.arange(n), deg)
        order = np.lexsort((idx, rows))
        idx = idx[order]
        self.x_rest_s, self.q_rest_s, self.radii_s, self.m_s = x, q, radii, m
        # the graphs' surface normals in each particle's own frame (rotated with it); zero for
        # particles that are not on a face of their mesh
        rot = quat_to_matrix_np(q)  # (N, 3, 3) rest rotations, solver order
        self.face_normal_s = np.ascontiguousarray(np.einsum("nji,nj->ni", rot, normal))
        self.body_s, self.object_s = body, obj
        self.nbr_ptr_s, self.nbr_idx_s = ptr, idx

        # ---- per-particle material
        mat_of = lambda attr, dtype=np.float64: np.array(  # noqa: E731
            [getattr(materials[k], attr) for k in obj], dtype=dtype)
        self.stiffness_s = mat_of("stiffness")
        self.rigid_s = self.stiffness_s >= 1.0
        self.bounce_s = mat_of("bounce")
        self.mu_s_s = mat_of("static_friction")
        self.mu_k_s = mat_of("dynamic_friction")
        self.self_collision_s = mat_of("self_collision", np.bool_) & ~self.rigid_s

        # ---- pins
        pinned = np.zeros(n, dtype=np.bool_)
        self.pin_groups: list[tuple[int, np.ndarray, Callable | None]] = []
        for k, pin in self.pins.items():
            s_idx = inv[pin.indices + self.object_offsets[k]]
            pinned[s_idx] = True
            self.pin_groups.append((k, s_idx, pin.target))
        self.pinned_s = pinned
        self.inv_m_s = np.where(pinned, 0.0, 1.0 / m)

        # ---- soft clusters: member weights m_j / (deg_j + 1) conserve momentum exactly
        self.cluster_w_s = m / (deg + 1.0)
        cw_sum = self.cluster_w_s.copy()
        c_sum = self.cluster_w_s[:, None] * x
        np.add.at(cw_sum, rows, self.cluster_w_s[idx])
        np.add.at(c_sum, rows, self.cluster_w_s[idx][:, None] * x[idx])
        self.cluster_wsum_s = cw_sum
        self.cluster_rest_centre_s = c_sum / cw_sum[:, None]

        # ---- bodies: contiguous ranges in solver order
        bstart = np.searchsorted(body, np.arange(self.body_count + 1))
        self.body_ptr_s = bstart.astype(np.int64)
        self.body_rigid = np.array([materials[k].rigid for k in self.body_object], dtype=np.bool_)
        self.body_damping = np.array([materials[k].damping for k in self.body_object])
        self.body_stiffness = np.array([materials[k].stiffness for k in self.body_object])
        self.body_mass = np.add.reduceat(m, bstart[:-1]) if n else np.zeros(0)
        self.body_rest_centre = np.add.reduceat(m[:, None] * x, bstart[:-1], axis=0) / self.body_mass[:, None]
        self.body_pinned = np.add.reduceat(pinned.astype(np.int64), bstart[:-1]) > 0
        self.rest_rel_s = x - self.body_rest_centre[body]
        ell = np.einsum("nij,nj,nkj->nik", rot, radii**2, rot) * (m / 5.0)[:, None, None]
        self.body_ellipsoids = np.add.reduceat(ell, bstart[:-1], axis=0) if n else np.zeros((0, 3, 3))
        # size of each body: radius of gyration of its rest shape, the particles' volumes
        # included (> 0 for one particle); sets the body's time scale (settings.reference_step)
        second = np.add.reduceat(m * np.sum(self.rest_rel_s**2, axis=1), bstart[:-1]) if n else np.zeros(0)
        self.body_length = np.sqrt((second + np.trace(self.body_ellipsoids, axis1=1, axis2=2))
                                   / self.body_mass) if n else np.zeros(0)
        # rest inertia about the mass centre (the particles' own ellipsoids included, so a
        # one-particle body has one) and its inverse, for the rigid plane contacts
        inertia = np.einsum("n,nij->nij", m, np.einsum("ni,ni->n", self.rest_rel_s, self.rest_rel_s)[:, None, None]
                            * np.eye(3) - np.einsum("ni,nj->nij", self.rest_rel_s, self.rest_rel_s))
        body_inertia = (np.add.reduceat(inertia, bstart[:-1], axis=0) if n else np.zeros((0, 3, 3)))
        body_inertia = body_inertia + (np.trace(self.body_ellipsoids, axis1=1, axis2=2)[:, None, None]
                                       * np.eye(3) - self.body_ellipsoids)
        self.body_inv_inertia = np.linalg.pinv(body_inertia) if n else np.zeros((0, 3, 3))
        from .settings import reference_step

        self.body_reference_step = np.array([reference_step(L) for L in self.body_length])
        # fixed-size chunks for deterministic reductions
        cs, ce, cb = [], [], []
        self.body_chunk_ptr = np.zeros(self.body_count + 1, dtype=np.int64)
        for b in range(self.body_count):
            for s0 in range(int(bstart[b]), int(bstart[b + 1]), CHUNK):
                cs.append(s0)
                ce.append(min(s0 + CHUNK, int(bstart[b + 1])))
                cb.append(b)
            self.body_chunk_ptr[b + 1] = len(cs)
        self.chunk_start = np.asarray(cs, dtype=np.int64)
        self.chunk_end = np.asarray(ce, dtype=np.int64)
        self.chunk_body = np.asarray(cb, dtype=np.int64)

        # ---- stages this model needs
        soft_bodies = ~self.body_rigid
        self.uses_soft = bool(np.any(~self.rigid_s))
        self.uses_rigid = bool(np.any(self.rigid_s))
        self.uses_ground = ground is not None
        self.uses_inter_body = self.body_count > 1
        self.uses_self_collision = bool(np.any(self.self_collision_s))
        self.uses_pairs = self.uses_inter_body or self.uses_self_collision
        # contacts between bodies lean towards the surfaces' normals (contacts._narrow_phase)
        self.uses_face_normals = self.uses_inter_body and bool(np.any(normal != 0.0))
        # the goal springs are damped (settings.GOAL_DAMPING_RATIO) even at damping 0
        self.uses_damping = bool(np.any((self.body_damping[soft_bodies] > 0.0)
                                        | (self.body_stiffness[soft_bodies] > 0.0)))
        self.uses_pins = bool(pinned.any())
        # ---- goals: (object, solver indices of its particles in graph order, Goal)
        goal_w = np.zeros(n)
        goal_stiffness = np.zeros(n)
        goal_damping = np.zeros(n)
        self.goal_groups: list[tuple[int, np.ndarray, Goal]] = []
        for k, goal in self.goals.items():
            s_idx = inv[np.arange(counts[k]) + self.object_offsets[k]]
            goal_w[s_idx] = goal.weights
            goal_stiffness[s_idx] = goal.stiffness
            goal_damping[s_idx] = goal.damping
            self.goal_groups.append((k, s_idx, goal))
        goal_w[pinned] = 0.0  # a pin follows its own target
        self.goal_w_s = goal_w
        self.goal_stiffness_s = goal_w * goal_stiffness  # the spring's: weight × stiffness
        self.goal_damping_s = np.where(goal_w > 0.0, goal_damping, 0.0)
        self.uses_goals = bool(np.any(self.goal_stiffness_s > 0.0)
                               or np.any(self.goal_damping_s > 0.0))
        # ---- fracture: each particle's break strain (the material's / its weight; 0 = never)
        breakable = np.ones(n)
        for k, values in self.break_weights.items():
            breakable[inv[np.arange(counts[k]) + self.object_offsets[k]]] = values
        material_strain = mat_of("break_strain")
        self.break_strain_s = np.where(breakable > 0.0,
                                       material_strain / np.where(breakable > 0.0, breakable, 1.0), 0.0)
        self.uses_fracture = bool(np.any(self.break_strain_s > 0.0))
        mus = float(self.mu_s_s.max() + self.mu_k_s.max())
        self.max_radius = float(radii.max())
        self.bound_s = radii.max(axis=1)
        # ---- static mesh colliders: triangles binned once in a grid of the particles' size
        self.colliders = colliders
        self.uses_colliders = bool(colliders)
        self.uses_moving_colliders = any(c.motion is not None for c in colliders)
        self.collider_grid = None
        col_mus = 0.0
        if self.uses_colliders:
            from .colliders import build_triangle_grid

            self.collider_grid = build_triangle_grid(colliders, float(self.bound_s.max()))
            col_mus = max(c.static_friction + c.dynamic_friction for c in colliders)
        self.uses_friction = (self.uses_ground and (mus > 0 or ground.static_friction > 0
                                                    or ground.dynamic_friction > 0)) or (
            self.uses_pairs and mus > 0) or (self.uses_colliders and (mus > 0 or col_mus > 0))
        self.soft_s = ~self.rigid_s
        # rigid bodies without pins meet the ground, colliders and other bodies as bodies
        # (.rigid_contacts); the particle-level contacts leave their particles out
        self.body_unpinned_rigid = self.body_rigid & ~self.body_pinned
        self.unpinned_rigid_s = self.body_unpinned_rigid[body] if n else np.zeros(0, dtype=np.bool_)
        self.uses_rigid_contacts = bool(self.body_unpinned_rigid.any()) and (
            self.uses_ground or self.uses_colliders or self.uses_inter_body)
        body_inv_mass = 1.0 / self.body_mass
        self.contact_w_s = np.where(pinned, 0.0, np.where(self.rigid_s, body_inv_mass[body], 1.0 / m))
        return self

    # ---------------------------------------------------------------- helpers
    def max_spring_omega(self) -> float:
        """Largest goal-spring angular frequency ω₀ (rad/s) of the soft particles (0 if none).

        A substep h resolves those springs only when ω₀·h ≪ 1; above that XPBD's implicit
        integration damps them by an amount that depends on h (the quality report uses this to
        pick a reference fine enough to be converged).
        """
        from .settings import spring_omega

        soft = ~self.rigid_s
        if not np.any(soft):
            return 0.0
        steps = self.body_reference_step[self.body_s[soft]]
        return float(max(spring_omega(s, t) for s, t in zip(self.stiffness_s[soft], steps)))

    def stages(self) -> dict[str, bool]:
        """Which solver stages run (and get compiled) for this model."""
        return {
            "soft_shape_matching": self.uses_soft,
            "rigid_fit": self.uses_rigid,
            "rigid_body_contacts": self.uses_rigid_contacts,
            "ground": self.uses_ground,
            "colliders": self.uses_colliders,
            "inter_body_contacts": self.uses_inter_body,
            "face_normals": self.uses_face_normals,
            "self_contacts": self.uses_self_collision,
            "friction": self.uses_friction,
            "damping": self.uses_damping,
            "pins": self.uses_pins,
            "goals": self.uses_goals,
            "forces": self.uses_forces,
            "fracture": self.uses_fracture,
        }

    def without_edges(self, graphs: Sequence[ParticleGraph]) -> "Model":
        """The model of the same scene with each object's graph replaced by ``graphs`` (the same
        particles, fewer edges: :func:`.fracture.cut_graph`); pins, goals, colliders, ground,
        force fields and break weights carry over, so a fractured body's pieces get their own
        bodies."""
        return Model.build(graphs, self.materials, self.settings, ground=self.ground,
                           pins=self.pins, colliders=self.colliders_in, goals=self.goals,
                           forces=self.forces, break_weights=self.break_weights)

    def to_solver_order(self, a: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(np.asarray(a)[self.perm])

    def to_input_order(self, a_s: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(np.asarray(a_s)[self.inv_perm])

    def object_slice(self, k: int) -> slice:
        """Rows of object k in input-order arrays (State fields)."""
        return slice(int(self.object_offsets[k]), int(self.object_offsets[k + 1]))

    def rest_positions(self) -> np.ndarray:
        """(N, 3) rest positions in input order."""
        return self.to_input_order(self.x_rest_s)

    def describe_particle(self, s: int) -> tuple[int, int, int]:
        """(object, body, graph-local index) of solver particle s."""
        i = int(self.perm[s])
        k = int(self.object_of_particle[i])
        return k, int(self.body_of_particle[i]), i - int(self.object_offsets[k])
