"""Blender objects and settings → the core's frozen ``Scene`` (all in world space).

Runs in the main thread (reads ``bpy`` data); what it returns is plain arrays and dataclasses
that a worker thread can bake without touching Blender.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from . import convert, env, particles


@dataclass
class BakeTarget:
    """One soft body to bake: the Blender object name and its vertex count."""

    name: str
    vertex_count: int


def _core_errors() -> Any:
    return env.core_module("errors")


def generator_settings(obj: Any) -> Any:
    gen = env.core_module("generator")
    o = obj.opd
    kwargs: dict[str, Any] = {"density": float(o.density)}
    if o.max_radius > 0:
        kwargs["max_radius"] = float(o.max_radius)
    if o.num_candidate_centers > 0:
        kwargs["num_candidate_centers"] = int(o.num_candidate_centers)
    if o.max_distance_neighbors > 0:
        kwargs["max_distance_neighbors"] = float(o.max_distance_neighbors)
    if o.max_num_neighbors > 0:
        kwargs["max_num_neighbors"] = int(o.max_num_neighbors)
    return gen.GeneratorSettings(**kwargs)


def material(obj: Any) -> Any:
    solver = env.core_module("solver")
    o = obj.opd
    return solver.Material(
        stiffness=float(o.stiffness),
        damping=float(o.damping),
        bounce=float(o.bounce),
        static_friction=float(o.friction),
        dynamic_friction=float(o.friction),
        self_collision=bool(o.self_collision),
    )


def mesh_arrays(obj: Any) -> tuple[np.ndarray, np.ndarray]:
    """(vertices local (V,3), triangles (F,3)) of the object's own mesh, before modifiers."""
    errors = _core_errors()
    if obj.type != "MESH":
        raise errors.InputError(f"{obj.name}: is a {obj.type.lower()}, not a mesh; OPD simulates mesh objects only")
    mesh = obj.data
    if len(mesh.vertices) == 0 or len(mesh.polygons) == 0:
        raise errors.InputError(f"{obj.name}: the mesh has no faces; OPD needs a closed surface mesh")
    return convert.mesh_vertices(mesh), convert.mesh_triangles(mesh)


@dataclass
class ParticleInputs:
    """What shapes one object's particles, read in the main thread (a worker generates from it).

    ``key`` is :func:`.particles.particle_key` of the rest; ``panel`` the cheap inputs the panel
    compares (:func:`.particles.panel_inputs`); ``previous_seconds`` how long the object's last
    generation took (an estimate for this one, 0 if unknown).
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    matrix_world: np.ndarray
    settings: Any
    key: str
    panel: dict[str, Any]
    previous_seconds: float = 0.0

    def world_vertices(self) -> np.ndarray:
        return env.core_module("scene").transform_points(self.matrix_world, self.vertices)


def particle_inputs(obj: Any) -> ParticleInputs:
    vertices, faces = mesh_arrays(obj)
    matrix = convert.matrix_to_array(obj.matrix_world)
    settings = generator_settings(obj)
    key = particles.particle_key(vertices, faces, matrix, settings.to_dict(), env.core().__version__)
    return ParticleInputs(obj.name, vertices, faces, matrix, settings, key, particles.panel_inputs(obj),
                          float(obj.opd.generate_seconds))


def generate(inputs: ParticleInputs) -> Any:
    """The world-space graph of ``inputs``: exactly the call a bake without a graph makes
    (``opd_core.bake.prepare``), so a stored graph bakes bit-identically to a fresh one. Needs no
    ``bpy``: runs in a worker thread."""
    generator = env.core_module("generator")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the generator's warnings are in graph.meta
        return generator.generate_graph(inputs.world_vertices(), inputs.faces, inputs.settings)


def body_spec(obj: Any, inputs: ParticleInputs | None = None, graph: Any = None) -> Any:
    """The core's ``BodySpec`` of ``obj``; ``graph`` (world space) skips its generation."""
    scene_mod = env.core_module("scene")
    errors = _core_errors()
    if inputs is None:
        vertices, faces = mesh_arrays(obj)
        matrix = convert.matrix_to_array(obj.matrix_world)
        settings = generator_settings(obj)
    else:
        vertices, faces, matrix, settings = inputs.vertices, inputs.faces, inputs.matrix_world, inputs.settings
    try:
        pins = convert.group_vertices(obj, obj.opd.pin_group)
    except KeyError:
        raise errors.InputError(
            f"{obj.name}: pin group {obj.opd.pin_group!r} does not exist; pick one of "
            f"{[g.name for g in obj.vertex_groups]} or clear the field"
        ) from None
    if pins is not None and len(pins) == 0:
        pins = None
    return scene_mod.BodySpec(
        name=obj.name,
        vertices=vertices,
        faces=faces,
        matrix_world=matrix,
        material=material(obj),
        generator=settings,
        pin_vertices=pins,
        graph=graph,
    )


def collider_spec(obj: Any) -> Any:
    scene_mod = env.core_module("scene")
    vertices, faces = mesh_arrays(obj)
    return scene_mod.ColliderSpec(
        name=obj.name,
        vertices=vertices,
        faces=faces,
        matrix_world=convert.matrix_to_array(obj.matrix_world),
        static_friction=float(obj.opd.friction),
        dynamic_friction=float(obj.opd.friction),
    )


def solver_settings(scene: Any) -> Any:
    solver = env.core_module("solver")
    s = scene.opd
    return solver.SolverSettings(
        fps=float(scene.render.fps) / float(scene.render.fps_base),
        substeps=int(s.substeps),
        iterations=int(s.iterations),
        gravity=tuple(float(g) for g in s.gravity),
    )


def collider_objects(scene: Any) -> list[Any]:
    """The scene's objects whose OPD role is Collider."""
    return [o for o in scene.objects if o.opd.role == "COLLIDER"]


def build_scene(scene: Any, bodies: Sequence[Any], colliders: Sequence[Any],
                body_specs: Sequence[Any] | None = None) -> Any:
    """The core ``Scene`` for ``bodies`` (soft-body objects) and ``colliders`` in ``scene``;
    ``body_specs`` replaces the ``BodySpec`` of each body when given."""
    scene_mod = env.core_module("scene")
    solver = env.core_module("solver")
    ground = solver.Ground(height=float(scene.opd.ground_height)) if scene.opd.use_ground else None
    return scene_mod.Scene(
        solver=solver_settings(scene),
        bodies=tuple(body_specs) if body_specs is not None else tuple(body_spec(o) for o in bodies),
        ground=ground,
        colliders=tuple(collider_spec(o) for o in colliders),
        frame_start=int(scene.frame_start),
        frame_end=int(scene.frame_end),
    )
