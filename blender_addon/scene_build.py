"""Blender objects and settings → the core's frozen ``Scene`` (all in world space).

Runs in the main thread (reads ``bpy`` data); what it returns is plain arrays and dataclasses
that a worker thread can bake without touching Blender. Objects are read as the animated scene
shows them (:mod:`.evaluated`): a body starts from its evaluated mesh at the start frame and
follows its animation (goals, pins, inherited motion); a collider moves and deforms as it does
in the scene.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from . import convert, env, evaluated, particles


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
        # plasticity (issue 18)
        plastic_yield=float(o.plastic_yield),
        plastic_creep=float(o.plastic_creep),
        plastic_max=float(o.plastic_max),
        break_strain=float(o.break_strain),
    )


def _scene() -> Any:
    import bpy

    return bpy.context.scene


def check_mesh(obj: Any) -> None:
    """Raise the core's ``InputError`` unless ``obj`` is a mesh object with faces."""
    errors = _core_errors()
    if obj.type != "MESH":
        raise errors.InputError(f"{obj.name}: is a {obj.type.lower()}, not a mesh; OPD simulates mesh objects only")
    mesh = obj.data
    if len(mesh.vertices) == 0 or len(mesh.polygons) == 0:
        raise errors.InputError(f"{obj.name}: the mesh has no faces; OPD needs a closed surface mesh")


def read_start(obj: Any) -> evaluated.Reading:
    """``obj`` (a soft body) checked and read at the scene's start frame only (no animation)."""
    check_mesh(obj)
    return evaluated.read_start(_scene(), [obj])[obj.name]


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


def particle_inputs(obj: Any, reading: evaluated.Reading | None = None) -> ParticleInputs:
    """What shapes ``obj``'s particles: its mesh and matrix at the start frame (read unless
    ``reading`` is given)."""
    if reading is None:
        reading = read_start(obj)
    vertices, faces, matrix = reading.vertices, reading.faces, reading.matrix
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


def _missing_group(obj: Any, what: str, name: str) -> Exception:
    return _core_errors().InputError(
        f"{obj.name}: {what} group {name!r} does not exist; pick one of "
        f"{[g.name for g in obj.vertex_groups]} or clear the field")


def goal_weights(obj: Any) -> Any:
    """The body's goal weight per vertex, 0..1: the goal group's weights, ``goal_default`` for
    the vertices outside it (one number when every vertex has the same)."""
    o = obj.opd
    default = float(o.goal_default)
    if not o.goal_group:
        return default
    try:
        weights = convert.group_weights(obj, o.goal_group, default)
    except KeyError:
        raise _missing_group(obj, "goal", o.goal_group) from None
    return float(weights[0]) if np.all(weights == weights[0]) else weights


def break_weights(obj: Any) -> Any:
    """How breakable each vertex's region is, 0..1 (fracture): the break group's weights, 0 for
    the vertices outside it (they never break); 1 for every vertex without a group."""
    o = obj.opd
    if not o.break_group:
        return 1.0
    try:
        weights = convert.group_weights(obj, o.break_group, 0.0)
    except KeyError:
        raise _missing_group(obj, "break", o.break_group) from None
    return float(weights[0]) if np.all(weights == weights[0]) else weights


def body_spec(obj: Any, inputs: ParticleInputs | None = None, graph: Any = None,
              reading: evaluated.Reading | None = None) -> Any:
    """The core's ``BodySpec`` of ``obj``; ``graph`` (world space) skips its generation.

    ``reading`` (:func:`.evaluated.read_objects` over the bake's frames) gives the body its
    animation; without it the body is read at the start frame only (no animation)."""
    scene_mod = env.core_module("scene")
    if reading is None:
        reading = read_start(obj)
    if inputs is None:
        inputs = particle_inputs(obj, reading)
    try:
        pins = convert.group_vertices(obj, obj.opd.pin_group)
    except KeyError:
        raise _missing_group(obj, "pin", obj.opd.pin_group) from None
    if pins is not None and len(pins) == 0:
        pins = None
    o = obj.opd
    weights = goal_weights(obj)
    pulled = bool(np.any(np.asarray(weights) > 0.0))
    return scene_mod.BodySpec(
        name=obj.name,
        vertices=inputs.vertices,
        faces=inputs.faces,
        matrix_world=inputs.matrix_world,
        velocity=tuple(float(v) for v in o.initial_velocity),
        angular_velocity=tuple(float(w) for w in o.initial_angular_velocity),
        material=material(obj),
        generator=inputs.settings,
        pin_vertices=pins,
        animation=reading.animation(hold=pulled),
        goal_weights=weights,
        goal_stiffness=float(o.goal_stiffness),
        goal_damping=float(o.goal_damping),
        inherit_velocity=bool(o.inherit_velocity),
        break_weights=break_weights(obj) if o.break_strain > 0.0 else 1.0,
        graph=graph,
    )


def collider_spec(obj: Any, reading: evaluated.Reading | None = None) -> Any:
    """The core's ``ColliderSpec`` of ``obj``: its evaluated mesh (the whole stack) at the start
    frame, moving and deforming as ``reading`` says (still without it)."""
    scene_mod = env.core_module("scene")
    if reading is None:
        check_mesh(obj)
        reading = evaluated.read_objects(_scene(), [], [obj], frames=[int(_scene().frame_start)])[obj.name]
    return scene_mod.ColliderSpec(
        name=obj.name,
        vertices=reading.vertices,
        faces=reading.faces,
        matrix_world=reading.matrix,
        static_friction=float(obj.opd.friction),
        dynamic_friction=float(obj.opd.friction),
        animation=reading.animation(),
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


#: Blender field types OPD reads, and the core's kind of each
FIELD_KINDS = {"WIND": "wind", "FORCE": "point"}


def field_objects(scene: Any) -> list[Any]:
    """The scene's objects with a Wind or Force field (``Object.field.type``); one disabled in
    viewports (``hide_viewport``, which takes it out of Blender's own simulations too) is not
    read."""
    return [o for o in scene.objects
            if getattr(o, "field", None) is not None and o.field.type in FIELD_KINDS
            and not o.hide_viewport]


def _matrix_at(scene: Any, obj: Any, frame: int) -> np.ndarray:
    current, subframe = scene.frame_current, scene.frame_subframe
    if current == frame and subframe == 0.0:
        return np.array(obj.matrix_world, dtype=np.float64)
    scene.frame_set(frame)
    try:
        return np.array(obj.matrix_world, dtype=np.float64)
    finally:
        scene.frame_set(current, subframe=subframe)


def force_field(obj: Any, matrix: np.ndarray | None = None) -> Any:
    """The core's ``ForceField`` of a Wind or Force field object (Blender's ``FieldSettings``):
    strength, Flow as the drag, noise and seed, the falloff (type, power, min/max distance,
    radial min/max for tube and cone); the field's z axis is the wind's direction and the
    axis of a tube or cone. ``matrix`` is its ``matrix_world`` (the current one if None)."""
    solver = env.core_module("solver")
    f = obj.field
    m = np.array(obj.matrix_world, dtype=np.float64) if matrix is None else matrix
    return solver.ForceField(
        kind=FIELD_KINDS[f.type],
        name=obj.name,
        strength=float(f.strength),
        direction=tuple(float(a) for a in m[:3, 2]),
        location=tuple(float(a) for a in m[:3, 3]),
        drag=float(f.flow),
        falloff=str(f.falloff_type).lower(),
        falloff_power=float(f.falloff_power),
        min_distance=float(f.distance_min) if f.use_min_distance else 0.0,
        max_distance=float(f.distance_max) if f.use_max_distance else 0.0,
        radial_power=float(f.radial_falloff),
        radial_min=float(f.radial_min) if f.use_radial_min else 0.0,
        radial_max=float(f.radial_max) if f.use_radial_max else 0.0,
        noise=float(f.noise),
        seed=int(f.seed),
    )


def force_fields(scene: Any) -> tuple[Any, ...]:
    """Every Wind and Force field of ``scene`` at its start frame (:func:`force_field`);
    keyframes on a field after the start frame are not followed."""
    return tuple(force_field(o, _matrix_at(scene, o, int(scene.frame_start)))
                 for o in field_objects(scene))


def collider_objects(scene: Any) -> list[Any]:
    """The scene's objects whose OPD role is Collider."""
    return [o for o in scene.objects if o.opd.role == "COLLIDER"]


def read(scene: Any, bodies: Sequence[Any], colliders: Sequence[Any]) -> dict[str, evaluated.Reading]:
    """Every body and collider over the bake's frames (:func:`.evaluated.read_objects`: a
    deforming body's vertices at every frame where goals or pins follow them), after the checks
    of :func:`check_mesh`."""
    for obj in list(bodies) + list(colliders):
        check_mesh(obj)
    followed = [o.name for o in bodies if o.opd.goal_default > 0.0 or o.opd.goal_group or o.opd.pin_group]
    return evaluated.read_objects(scene, bodies, colliders, all_rows=followed)


def build_scene(scene: Any, bodies: Sequence[Any], colliders: Sequence[Any],
                body_specs: Sequence[Any] | None = None,
                readings: dict[str, evaluated.Reading] | None = None) -> Any:
    """The core ``Scene`` for ``bodies`` (soft-body objects) and ``colliders`` in ``scene``;
    ``body_specs`` replaces the ``BodySpec`` of each body when given, ``readings``
    (:func:`read`) what is read of the objects (read here when not given)."""
    scene_mod = env.core_module("scene")
    solver = env.core_module("solver")
    if readings is None:
        readings = read(scene, [] if body_specs is not None else bodies, colliders)
    ground = solver.Ground(height=float(scene.opd.ground_height)) if scene.opd.use_ground else None
    return scene_mod.Scene(
        solver=solver_settings(scene),
        bodies=tuple(body_specs) if body_specs is not None else tuple(
            body_spec(o, reading=readings[o.name]) for o in bodies),
        ground=ground,
        colliders=tuple(collider_spec(o, readings[o.name]) for o in colliders),
        frame_start=int(scene.frame_start),
        frame_end=int(scene.frame_end),
        forces=force_fields(scene),
    )
