"""Scenes: what to bake, as frozen dataclasses built in code or read from a TOML file.

A scene file (``tomllib``) describes what the Blender add-on describes from its objects::

    [solver]                 # fps, frames (or frame_start / frame_end), substeps, iterations, gravity...
    fps = 24
    frames = 48
    substeps = 8

    [ground]                 # optional; absent means no ground
    height = 0.0

    [skinning]               # optional: method = "lbs" | "dqs", influences, falloff
    method = "lbs"

    [[body]]                 # one per simulated mesh
    name = "bunny"           # default: the mesh file's stem
    mesh = "meshes/bunny.ply"   # relative to the scene file
    location = [0, 0, 0.5]   # metres
    rotation = [90, 0, 0]    # Euler XYZ degrees (3 numbers) or a quaternion w, x, y, z (4 numbers)
    scale = 1.0              # one number or three
    velocity = [0, 0, 0]     # m/s, world
    angular_velocity = [0, 0, 0]   # rad/s, world
    preset = "rubber"        # optional: rubber, jelly, flesh, wood, metal, clay or glass (opd_core.presets)
                             # sets the material keys and density; keys given here override it
    stiffness = 1.0          # and every other Material field; friction = sets static and dynamic
    density = 1000.0         # kg/m³ (goes to the generator, which computes the masses)
    pin_vertices = [0, 1]    # optional: vertices held in place (to the animation, if any)
    animation = "walk.npz"   # optional: frames (F,) + matrix_world (F, 4, 4) or vertices (F, V, 3)
    goal_weights = 0.5       # 0..1 pull towards the animation (0 = free), or "weights.npy" (V,)
    goal_stiffness = 0.5     # 0..1, like stiffness
    goal_damping = 0.1       # 0..1
    inherit_velocity = true  # start with the animation's velocity and spin (plus velocity)
    break_strain = 0.05      # a Material field: edges stretched 5 % break (0 = never)
    break_weights = "w.npy"  # 0..1 how breakable each vertex's region is (0 = never), or a number
    [body.generator]         # GeneratorSettings fields: max_radius, num_candidate_centers, ...

    [[collider]]             # optional meshes: name, mesh, location, rotation, scale, friction,
                             # animation (keyframed or deforming, as a body's)

    [[force]]                # optional force fields (Blender's Wind and Force)
    kind = "wind"            # "wind" | "point"
    strength = 5.0           # m/s²; a point force pushes away (> 0) or pulls (< 0)
    direction = [1, 0, 0]    # wind: the way it blows; location = [x, y, z] for a point force
    drag = 1.0               # 1/s: terminal speed strength / drag (wind default 1, point 0)
    falloff = "sphere"       # "sphere" | "tube" | "cone", with falloff_power, min_distance,
                             # max_distance, radial_power, radial_min, radial_max
    noise = 0.0              # m/s² added to the strength, with noise_scale (m),
                             # noise_frequency (Hz), seed

Unknown keys, wrong types and out-of-range values raise :class:`~opd_core.errors.OPDError`
naming the file, the table and the key. The keys accepted for ``[solver]``, ``[ground]``, the
material and ``[body.generator]`` are the fields of :class:`~opd_core.solver.SolverSettings`,
:class:`~opd_core.solver.Ground`, :class:`~opd_core.solver.Material` and
:class:`~opd_core.generator.GeneratorSettings`, so a setting added there is accepted here;
``[[force]]`` takes the fields of :class:`~opd_core.solver.ForceField`.

Transforms: ``matrix_world`` maps the mesh's local vertices to world space (location · rotation ·
scale, like Blender's ``Object.matrix_world``). The bake simulates in world space and writes the
caches back in local coordinates.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from . import defaults as D
from .errors import FileFormatError, InputError, OPDError
from .skinning import SkinningSettings


# --------------------------------------------------------------------------- transforms
def euler_xyz_degrees_to_matrix(angles: tuple[float, float, float]) -> np.ndarray:
    """Blender's XYZ Euler (degrees) → 3×3 rotation ``Rz · Ry · Rx``."""
    ax, ay, az = (math.radians(a) for a in angles)
    cx, sx, cy, sy, cz, sz = math.cos(ax), math.sin(ax), math.cos(ay), math.sin(ay), math.cos(az), math.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def compose_matrix(
    location=(0.0, 0.0, 0.0), rotation: np.ndarray | None = None, scale=(1.0, 1.0, 1.0)
) -> np.ndarray:
    """4×4 ``T · R · S`` (``rotation`` a 3×3 matrix, identity if None)."""
    m = np.eye(4)
    r = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    m[:3, :3] = r * np.asarray(scale, dtype=np.float64)[None, :]
    m[:3, 3] = location
    return m


def transform_points(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4×4 affine matrix to (V, 3) points."""
    m = np.asarray(matrix, dtype=np.float64)
    return points @ m[:3, :3].T + m[:3, 3]


def _check_matrix(name: str, matrix: Any) -> np.ndarray:
    m = np.array(matrix, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise InputError(f"{name}: matrix_world must be a finite 4×4 matrix, got shape {m.shape}")
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0]):
        raise InputError(f"{name}: matrix_world must be affine (last row 0, 0, 0, 1), got {m[3].tolist()}")
    det = np.linalg.det(m[:3, :3])
    if not abs(det) > 1e-300 or abs(det) < 1e-12 * max(np.abs(m[:3, :3]).max() ** 3, 1e-300):
        raise InputError(f"{name}: matrix_world is singular (a scale of 0?); give every axis a non-zero scale")
    return m


def _vec3(name: str, value: Any) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise InputError(f"{name} = {value!r} must be three finite numbers")
    return tuple(float(a) for a in arr)  # type: ignore[return-value]


def _mesh_arrays(name: str, vertices: Any, faces: Any) -> tuple[np.ndarray, np.ndarray]:
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 1:
        raise InputError(f"{name}: vertices have shape {v.shape}; expected (V, 3) with V >= 1")
    if not np.all(np.isfinite(v)):
        raise InputError(f"{name}: vertex {int(np.argwhere(~np.isfinite(v))[0][0])} is not finite")
    if f.ndim != 2 or f.shape[1] != 3:
        raise InputError(f"{name}: faces have shape {f.shape}; expected (F, 3) triangles")
    if f.size and (f.min() < 0 or f.max() >= v.shape[0]):
        raise InputError(f"{name}: faces index vertices outside 0..{v.shape[0] - 1}")
    return v, f


# --------------------------------------------------------------------------- specs
def _solver_classes():
    from .solver import Ground, Material, SolverSettings

    return Material, Ground, SolverSettings


def _generator_settings_class():
    from .generator import GeneratorSettings

    return GeneratorSettings


@dataclass(frozen=True, eq=False)
class BodySpec:
    """One simulated mesh.

    Attributes
    ----------
    name : str
        Unique in the scene (case-insensitively); names the output ``<name>.pc2``, made a
        portable file name by :func:`opd_core.filenames.unique_file_names`.
    vertices : (V, 3) float64
        Mesh vertices in the mesh's local coordinates.
    faces : (F, 3) int64
        Triangles.
    matrix_world : (4, 4) float64
        Local → world (any invertible affine map, non-uniform scale included).
    velocity, angular_velocity : 3 floats
        Initial linear (m/s) and angular (rad/s) velocity, world frame.
    material : Material
        Defaults to ``Material()``.
    generator : GeneratorSettings
        Defaults to ``GeneratorSettings()``; applied to the world-space mesh.
    pin_vertices : (P,) int64 or None
        Vertices held in place; the particles nearest to them are pinned (to the animation,
        when the body has one).
    animation : Animation or None
        Where the scene puts the mesh at every frame (:mod:`opd_core.animation`): keyframed
        ``matrix_world`` rows (which then also place the body at the start frame, instead of
        ``matrix_world``) or world ``vertices`` rows (an armature).
    goal_weights : float or (V,) float64
        How strongly each vertex's particles are pulled towards the animation, 0..1 (0 = free,
        the default); one number for every vertex.
    goal_stiffness, goal_damping : float
        The goal springs' stiffness (0..1, like a material's; weight 1 with stiffness 1
        follows the animation exactly) and damping (0..1).
    inherit_velocity : bool
        Start with the velocity and spin the animation has at the start frame (plus
        ``velocity`` and ``angular_velocity``).
    break_weights : float or (V,) float64
        How breakable each vertex's region is, 0..1: its particles' break strain is the
        material's ``break_strain`` / weight (1, the default: the material's; 0.5: twice as
        tough; 0: never breaks). Only read when the material's ``break_strain`` > 0.
    graph : ParticleGraph or None
        A graph already generated for this body **in world space**; skips generation.
    source : str
        Where the body came from (file and table), for messages.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    matrix_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    angular_velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    material: Any = None
    generator: Any = None
    pin_vertices: np.ndarray | None = None
    animation: Any = None
    goal_weights: Any = D.GOAL_DEFAULT
    goal_stiffness: float = D.GOAL_STIFFNESS
    goal_damping: float = D.GOAL_DAMPING
    inherit_velocity: bool = D.INHERIT_VELOCITY
    break_weights: Any = 1.0
    graph: Any = None
    source: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise InputError(f"body name {self.name!r} must be a non-empty string")
        label = f"body {self.name!r}"
        v, f = _mesh_arrays(label, self.vertices, self.faces)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(self, "matrix_world", _check_matrix(label, self.matrix_world))
        object.__setattr__(self, "velocity", _vec3(f"{label}: velocity", self.velocity))
        object.__setattr__(self, "angular_velocity", _vec3(f"{label}: angular_velocity", self.angular_velocity))
        if self.material is None:
            object.__setattr__(self, "material", _solver_classes()[0]())
        if self.generator is None:
            object.__setattr__(self, "generator", _generator_settings_class()())
        if self.pin_vertices is not None:
            pins = np.asarray(self.pin_vertices)
            if pins.size and pins.dtype.kind not in "iu":
                raise InputError(f"{label}: pin_vertices must be whole vertex indices")
            pins = np.unique(pins.astype(np.int64).reshape(-1))
            if pins.size and (pins[0] < 0 or pins[-1] >= v.shape[0]):
                raise InputError(f"{label}: pin_vertices must lie in 0..{v.shape[0] - 1}")
            object.__setattr__(self, "pin_vertices", pins)
        self._check_animation(label, v.shape[0])
        self._check_break_weights(label, v.shape[0])

    def _check_break_weights(self, label: str, vertex_count: int) -> None:
        w = _vertex_weights(label, "break_weights", self.break_weights, vertex_count,
                            lambda bad: f"{label}: break_weights = {bad!r} must lie in 0..1 (0 never "
                                        f"breaks, 1 breaks at break_strain)")
        object.__setattr__(self, "break_weights", float(w) if w.ndim == 0 else w)

    def _check_animation(self, label: str, vertex_count: int) -> None:
        from .animation import Animation
        from .validate import in_range

        a = self.animation
        if a is not None:
            if not isinstance(a, Animation):
                raise InputError(f"{label}: animation must be an Animation, got {type(a).__name__}")
            if a.vertex_count is not None and a.vertex_count != vertex_count:
                raise InputError(
                    f"{label}: the animation moves {a.vertex_count} vertices but the mesh has "
                    f"{vertex_count}; export the animation from the same mesh")
        w = _vertex_weights(label, "goal_weights", self.goal_weights, vertex_count,
                            lambda bad: f"{label}: goal_weights must lie in 0..1")
        object.__setattr__(self, "goal_weights", float(w) if w.ndim == 0 else w)
        if np.any(w > 0.0) and a is None:
            raise InputError(
                f"{label}: goal_weights > 0 need an animation to pull towards; give the body an "
                f"animation or set goal_weights = 0")
        for key in ("goal_stiffness", "goal_damping"):
            object.__setattr__(self, key, in_range(key, getattr(self, key), 0.0, 1.0, label))
        if not isinstance(self.inherit_velocity, (bool, np.bool_)):
            raise InputError(f"{label}: inherit_velocity = {self.inherit_velocity!r} must be true or false")

    @property
    def uses_goals(self) -> bool:
        """Whether any vertex is pulled towards the animation."""
        return self.animation is not None and bool(np.any(np.asarray(self.goal_weights) > 0.0))

    def start_matrix(self, frame_start: float) -> np.ndarray:
        """Local → world at the start frame: the matrix animation's there, else ``matrix_world``."""
        a = self.animation
        if a is not None and a.matrix_world is not None:
            return a.matrix(frame_start)
        return self.matrix_world

    def world_vertices(self) -> np.ndarray:
        """(V, 3) vertices in world space."""
        return transform_points(self.matrix_world, self.vertices)


def _vertex_weights(label: str, key: str, value: Any, vertex_count: int,
                    out_of_range: Callable[[float], str]) -> np.ndarray:
    """A body's ``key`` (goal or break weights): one number or one per vertex (V,), each in
    0..1; ``out_of_range(the first bad value)`` is the message when one is not."""
    try:
        w = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{label}: {key} must be a number or an array of numbers") from None
    if w.ndim != 0 and w.shape != (vertex_count,):
        raise InputError(
            f"{label}: {key} must be one number or one per vertex ({vertex_count}), got shape {w.shape}")
    flat = w.reshape(-1)
    bad = ~np.isfinite(flat) | (flat < 0.0) | (flat > 1.0)
    if bad.any():
        raise InputError(out_of_range(float(flat[np.argmax(bad)])))
    return w


@dataclass(frozen=True, eq=False)
class ColliderSpec:
    """A static mesh bodies collide with (world space through ``matrix_world``)."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    matrix_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    static_friction: float = 0.5
    dynamic_friction: float = 0.4
    animation: Any = None
    source: str = ""

    def __post_init__(self) -> None:
        from .animation import Animation
        from .validate import non_negative

        if not isinstance(self.name, str) or not self.name.strip():
            raise InputError(f"collider name {self.name!r} must be a non-empty string")
        label = f"collider {self.name!r}"
        v, f = _mesh_arrays(label, self.vertices, self.faces)
        if f.shape[0] < 1:
            raise InputError(f"{label}: a collider needs at least one triangle")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(self, "matrix_world", _check_matrix(label, self.matrix_world))
        object.__setattr__(self, "static_friction", non_negative("static_friction", self.static_friction, where=label))
        object.__setattr__(self, "dynamic_friction", non_negative("dynamic_friction", self.dynamic_friction, where=label))
        a = self.animation
        if a is not None:
            if not isinstance(a, Animation):
                raise InputError(f"{label}: animation must be an Animation, got {type(a).__name__}")
            if a.vertex_count is not None and a.vertex_count != v.shape[0]:
                raise InputError(
                    f"{label}: the animation moves {a.vertex_count} vertices but the mesh has "
                    f"{v.shape[0]}; export the animation from the same mesh")

    def world_vertices(self) -> np.ndarray:
        return transform_points(self.matrix_world, self.vertices)

    def world_vertices_at(self, frame: float) -> np.ndarray:
        """(V, 3) world vertices at scene ``frame`` (the animation's, else the still mesh's)."""
        a = self.animation
        if a is None:
            return self.world_vertices()
        return a.points(frame, self.vertices)


@dataclass(frozen=True, eq=False)
class Scene:
    """Everything a bake needs.

    ``frame_start``..``frame_end`` (inclusive) are the baked frames: ``frame_start`` is the rest
    state as given, every later frame is one solver step (``substeps × iterations``) after the
    previous one.
    """

    solver: Any
    bodies: tuple[BodySpec, ...]
    ground: Any = None
    colliders: tuple[ColliderSpec, ...] = ()
    frame_start: int = 1
    frame_end: int = 48
    skinning: SkinningSettings = field(default_factory=SkinningSettings)
    source: str = ""
    #: force fields (:class:`~opd_core.solver.ForceField`): wind and point forces
    forces: tuple[Any, ...] = ()

    def __post_init__(self) -> None:
        from .validate import integer

        object.__setattr__(self, "bodies", tuple(self.bodies))
        object.__setattr__(self, "colliders", tuple(self.colliders))
        from .solver.force_fields import as_force_fields

        object.__setattr__(self, "forces", as_force_fields(self.forces))
        where = self.source or "scene"
        if not self.bodies:
            raise InputError(f"{where}: a scene needs at least one [[body]]")
        for b in self.bodies:
            if not isinstance(b, BodySpec):
                raise InputError(f"{where}: bodies must be BodySpec, got {type(b).__name__}")
        for c in self.colliders:
            if not isinstance(c, ColliderSpec):
                raise InputError(f"{where}: colliders must be ColliderSpec, got {type(c).__name__}")
        seen: dict[str, str] = {}
        for b in self.bodies:
            key = b.name.lower()
            if key in seen:
                raise InputError(
                    f"{where}: two bodies are named {b.name!r} (names pick the output files, "
                    f"case-insensitively); give each body a unique name"
                )
            seen[key] = b.name
        start = integer("frame_start", self.frame_start, where)
        end = integer("frame_end", self.frame_end, where)
        if end < start:
            raise InputError(f"{where}: frame_end = {end} is before frame_start = {start}; bake at least one frame")
        object.__setattr__(self, "frame_start", start)
        object.__setattr__(self, "frame_end", end)
        if not isinstance(self.skinning, SkinningSettings):
            raise InputError(f"{where}: skinning must be a SkinningSettings")

    @property
    def frame_count(self) -> int:
        """Baked frames, the rest frame included."""
        return self.frame_end - self.frame_start + 1

    def with_overrides(
        self, *, frames: int | None = None, substeps: int | None = None, iterations: int | None = None,
        skinning: str | None = None,
    ) -> "Scene":
        """A copy with the command line's overrides applied (validated like the file)."""
        from .validate import positive_int

        changes: dict[str, Any] = {}
        if frames is not None:
            changes["frame_end"] = self.frame_start + positive_int("--frames", frames) - 1
        solver_changes = {}
        if substeps is not None:
            solver_changes["substeps"] = positive_int("--substeps", substeps)
        if iterations is not None:
            solver_changes["iterations"] = positive_int("--iterations", iterations)
        if solver_changes:
            changes["solver"] = dataclasses.replace(self.solver, **solver_changes)
        if skinning is not None:
            changes["skinning"] = dataclasses.replace(self.skinning, method=skinning)
        return dataclasses.replace(self, **changes) if changes else self

    def fingerprint(self, include_frames: bool = False) -> str:
        """SHA-256 of everything that determines the simulated frames (for checkpoints)."""
        h = hashlib.sha256()

        def add(obj: Any) -> None:
            h.update(repr(obj).encode())

        add(self.solver)
        add(self.ground)
        add(self.frame_start)
        if include_frames:
            add(self.frame_end)
        add(self.skinning)
        for b in self.bodies:
            add((b.name, b.velocity, b.angular_velocity, b.material, b.generator,
                 b.goal_stiffness, b.goal_damping, b.inherit_velocity))
            anim = b.animation
            for arr in (b.vertices, b.faces, b.matrix_world, b.pin_vertices,
                        np.asarray(b.goal_weights), np.asarray(b.break_weights),
                        *(_animation_arrays(anim))):
                h.update(b"none" if arr is None else np.ascontiguousarray(arr).tobytes())
            if b.graph is not None:
                for name in ("x", "q", "radii", "m", "nbr_ptr", "nbr_idx", "body", "normal"):
                    h.update(np.ascontiguousarray(getattr(b.graph, name)).tobytes())
        for c in self.colliders:
            add((c.name, c.static_friction, c.dynamic_friction))
            for arr in (c.vertices, c.faces, c.matrix_world, *(_animation_arrays(c.animation))):
                h.update(b"none" if arr is None else np.ascontiguousarray(arr).tobytes())
        for force in self.forces:
            add(force)
        return h.hexdigest()

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> "Scene":
        """Read and validate a TOML scene file (see the module docstring)."""
        path = Path(path)
        if not path.is_file():
            raise FileFormatError(f"scene file {str(path)!r} does not exist; check the path")
        try:
            with open(path, "rb") as f:
                data = tomllib.load(f)
        except tomllib.TOMLDecodeError as exc:
            raise FileFormatError(f"scene file {str(path)!r} is not valid TOML: {exc}") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise FileFormatError(f"scene file {str(path)!r} cannot be read: {exc}") from None
        return scene_from_dict(data, path)


def _animation_arrays(animation: Any) -> tuple[Any, ...]:
    if animation is None:
        return (None,)
    return (animation.frames, animation.matrix_world, animation.vertices)


# --------------------------------------------------------------------------- TOML → specs
_TOP_KEYS = ("solver", "ground", "skinning", "body", "collider", "force")
_FRAME_KEYS = ("frames", "frame_start", "frame_end")
_TRANSFORM_KEYS = ("location", "rotation", "scale")
_GOAL_KEYS = ("goal_weights", "goal_stiffness", "goal_damping", "inherit_velocity")
_BODY_KEYS = ("name", "mesh", *_TRANSFORM_KEYS, "velocity", "angular_velocity", "pin_vertices",
              "density", "friction", "generator", "animation", *_GOAL_KEYS, "preset", "break_weights")
_COLLIDER_KEYS = ("name", "mesh", *_TRANSFORM_KEYS, "static_friction", "dynamic_friction", "friction",
                  "animation")


class _Where:
    """File + table, the prefix of every message."""

    def __init__(self, path: Path, table: str) -> None:
        self.path = path
        self.table = table

    def __str__(self) -> str:
        return f"{self.path} [{self.table}]"

    def error(self, key: str, message: str) -> InputError:
        return InputError(f"{self}: {key} {message}")


def _check_keys(where: _Where, table: Mapping[str, Any], allowed: tuple[str, ...]) -> None:
    for key in table:
        if key not in allowed:
            close = difflib.get_close_matches(key, allowed, n=1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            raise InputError(
                f"{where}: unknown key {key!r}; {hint}valid keys are {', '.join(sorted(allowed))}"
            )


def _table(where: _Where, key: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise where.error(key, f"= {value!r} must be a table ([{key}]), not a {type(value).__name__}")
    return value


def _kind(value: Any) -> str:
    return type(value).__name__


def _number(where: _Where, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise where.error(key, f"= {value!r} is a {_kind(value)}, not a number; give a number")
    if not math.isfinite(value):
        raise where.error(key, f"= {value!r} is not finite; give a finite number")
    return float(value)


def _numbers(where: _Where, key: str, value: Any, lengths: tuple[int, ...]) -> tuple[float, ...]:
    want = " or ".join(str(n) for n in lengths)
    if not isinstance(value, list) or len(value) not in lengths:
        raise where.error(key, f"= {value!r} must be a list of {want} numbers")
    return tuple(_number(where, f"{key}[{i}]", v) for i, v in enumerate(value))


def _coerce_field(where: _Where, key: str, value: Any, default: Any) -> Any:
    """Check ``value`` against the type of a dataclass field's default; lists become tuples."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise where.error(key, f"= {value!r} is a {_kind(value)}, not a boolean; write true or false")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise where.error(key, f"= {value!r} is a {_kind(value)}, not an integer; give a whole number")
        return value
    if isinstance(default, float):
        return _number(where, key, value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise where.error(key, f"= {value!r} is a {_kind(value)}, not a string")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, list):
            raise where.error(key, f"= {value!r} must be a list of {len(default)} values")
        if len(value) != len(default):
            raise where.error(key, f"= {value!r} must have {len(default)} values, not {len(value)}")
        return tuple(_coerce_field(where, f"{key}[{i}]", v, d) for i, (v, d) in enumerate(zip(value, default)))
    if isinstance(value, list):
        return tuple(value)
    if isinstance(value, dict):
        raise where.error(key, f"must be a value, not a table")
    return value


def _field_defaults(cls) -> dict[str, Any]:
    out = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
            out[f.name] = f.default_factory()  # type: ignore[misc]
        else:
            out[f.name] = None
    return out


def _build(where: _Where, cls, values: dict[str, Any]):
    """``cls(**values)`` with its validation errors prefixed by the file and table."""
    try:
        return cls(**values)
    except OPDError as exc:
        raise InputError(f"{where}: {exc}") from None
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: {exc}") from None


def _settings(where: _Where, cls, table: Mapping[str, Any], extra: tuple[str, ...] = ()) -> tuple[Any, dict]:
    """Build ``cls`` from the keys of ``table`` that are its fields; return it and the rest."""
    defaults = _field_defaults(cls)
    _check_keys(where, table, tuple(defaults) + extra)
    values = {k: _coerce_field(where, k, v, defaults[k]) for k, v in table.items() if k in defaults}
    rest = {k: v for k, v in table.items() if k not in defaults}
    return _build(where, cls, values), rest


def _transform(where: _Where, table: Mapping[str, Any]) -> np.ndarray:
    loc = _numbers(where, "location", table.get("location", [0.0, 0.0, 0.0]), (3,))
    rot = table.get("rotation")
    if rot is None:
        r = np.eye(3)
    else:
        vals = _numbers(where, "rotation", rot, (3, 4))
        if len(vals) == 3:
            r = euler_xyz_degrees_to_matrix(vals)  # type: ignore[arg-type]
        else:
            from .quaternion import quat_to_matrix_np

            qn = math.sqrt(sum(v * v for v in vals))
            if qn < 1e-12:
                raise where.error("rotation", f"= {rot!r} is a zero quaternion; give w, x, y, z with w = 1 for none")
            r = quat_to_matrix_np(np.asarray(vals) / qn)
    sc = table.get("scale", 1.0)
    if isinstance(sc, list):
        scale = _numbers(where, "scale", sc, (3,))
    else:
        scale = (_number(where, "scale", sc),) * 3
    if any(s <= 0.0 for s in scale):
        raise where.error("scale", f"= {sc!r} must be > 0 on every axis; mirror the mesh file instead")
    return compose_matrix(loc, r, scale)


def _load_mesh(where: _Where, scene_path: Path, table: Mapping[str, Any]) -> tuple[Path, Any]:
    if "mesh" not in table:
        raise where.error("mesh", "is missing; give the mesh file, relative to the scene file")
    rel = table["mesh"]
    if not isinstance(rel, str) or not rel:
        raise where.error("mesh", f"= {rel!r} must be a file name (string)")
    mesh_path = Path(rel)
    if not mesh_path.is_absolute():
        mesh_path = scene_path.parent / mesh_path
    if not mesh_path.is_file():
        raise FileFormatError(
            f"{where}: mesh = {rel!r}: file {str(mesh_path)!r} does not exist; paths are relative "
            f"to the scene file"
        )
    from .meshio import load_mesh

    try:
        mesh = load_mesh(mesh_path)
    except OPDError as exc:
        raise FileFormatError(f"{where}: mesh = {rel!r}: {exc}") from None
    return mesh_path, mesh


def _body(scene_path: Path, index: int, table: Any, names: set[str]):
    Material, _, _ = _solver_classes()
    GeneratorSettings = _generator_settings_class()
    where = _Where(scene_path, f"body {index}")
    table = _table(where, "body", table)
    mat_fields = tuple(_field_defaults(Material))
    _check_keys(where, table, _BODY_KEYS + mat_fields)
    name = table.get("name")
    if name is not None and not isinstance(name, str):
        raise where.error("name", f"= {name!r} must be a string")
    mesh_path, mesh = _load_mesh(where, scene_path, table)
    if name is None:
        name = mesh_path.stem
        base, count = name, 2
        while name.lower() in names:
            name, count = f"{base}.{count:03d}", count + 1
    where = _Where(scene_path, f"body {index} {name!r}")
    names.add(name.lower())
    matrix = _transform(where, table)

    # a preset's values first (opd_core.presets), then the keys the table gives itself
    preset: dict[str, float] = {}
    mat_values: dict[str, Any] = {}
    if "preset" in table:
        from .presets import material_fields, preset_values

        preset = preset_values(table["preset"], str(where))
        mat_values.update((k, v) for k, v in material_fields(table["preset"]).items() if k in mat_fields)
    mat_values.update((k, table[k]) for k in mat_fields if k in table)
    if "friction" in table:
        fr = _number(where, "friction", table["friction"])
        for key in ("static_friction", "dynamic_friction"):
            if key in mat_fields:
                if key in table:
                    raise where.error("friction", f"and {key} are both given; give one of them")
                mat_values[key] = fr
    material, _ = _settings(where, Material, mat_values)

    gen_table = dict(_table(where, "generator", table.get("generator", {})))
    if "density" in table:
        if "density" in gen_table:
            raise where.error("density", "is given twice (in [[body]] and [body.generator]); keep one")
        gen_table["density"] = table["density"]
    elif "density" in preset and "density" not in gen_table:
        gen_table["density"] = preset["density"]
    generator, _ = _settings(_Where(scene_path, f"body {index} {name!r} generator"), GeneratorSettings, gen_table)

    pins = None
    if "pin_vertices" in table:
        raw = table["pin_vertices"]
        if not isinstance(raw, list) or not all(isinstance(p, int) and not isinstance(p, bool) for p in raw):
            raise where.error("pin_vertices", f"= {raw!r} must be a list of vertex indices (integers)")
        pins = np.asarray(raw, dtype=np.int64)
        nv = mesh.vertices.shape[0]
        if pins.size and (pins.min() < 0 or pins.max() >= nv):
            raise where.error("pin_vertices", f"has indices outside 0..{nv - 1} (the mesh has {nv} vertices)")
    try:
        return BodySpec(
            name=name,
            vertices=mesh.vertices,
            faces=mesh.faces,
            matrix_world=matrix,
            velocity=_numbers(where, "velocity", table.get("velocity", [0.0, 0.0, 0.0]), (3,)),  # type: ignore[arg-type]
            angular_velocity=_numbers(  # type: ignore[arg-type]
                where, "angular_velocity", table.get("angular_velocity", [0.0, 0.0, 0.0]), (3,)),
            material=material,
            generator=generator,
            pin_vertices=pins,
            source=f"{scene_path} [body {index}]",
            **_animation_fields(where, scene_path, table, mesh.vertices.shape[0]),
        )
    except OPDError as exc:
        raise InputError(f"{where}: {exc}") from None


def _animation(where: _Where, scene_path: Path, table: Mapping[str, Any]):
    """The table's ``animation = "FILE.npz"`` (relative to the scene file), or None."""
    from .animation import Animation

    if "animation" not in table:
        return None
    raw = table["animation"]
    if not isinstance(raw, str) or not raw.strip():
        raise where.error("animation", f"= {raw!r} must be the path of an .npz file")
    try:
        anim = Animation.load(scene_path.parent / raw, where=str(where))
    except OPDError as exc:
        raise where.error("animation", f"= {raw!r}: {exc}") from None
    moved = [k for k in _TRANSFORM_KEYS if k in table]
    if anim.matrix_world is not None and moved:
        raise where.error(
            "animation", f"holds matrix_world, which places the object at every frame, and "
            f"{', '.join(moved)} place it too; remove {', '.join(moved)}")
    return anim


def _animation_fields(where: _Where, scene_path: Path, table: Mapping[str, Any],
                      vertex_count: int) -> dict[str, Any]:
    """animation, goal_weights and break_weights (each a number or a .npy of shape (V,)),
    goal_stiffness, goal_damping and inherit_velocity of a [[body]]."""
    out: dict[str, Any] = {"animation": _animation(where, scene_path, table)}
    for key in ("goal_weights", "break_weights"):
        if key not in table:
            continue
        raw = table[key]
        if isinstance(raw, str):
            path = scene_path.parent / raw
            try:
                weights = np.load(path, allow_pickle=False)
            except (OSError, ValueError) as exc:
                raise where.error(key, f"= {raw!r} is not a readable .npy file ({exc})") from None
            if weights.shape != (vertex_count,):
                raise where.error(key, f"= {raw!r} has shape {weights.shape}; it needs "
                                  f"one weight per vertex ({vertex_count},)")
            out[key] = weights
        else:
            out[key] = _number(where, key, raw)
    for key in ("goal_stiffness", "goal_damping"):
        if key in table:
            out[key] = _number(where, key, table[key])
    if "inherit_velocity" in table:
        if not isinstance(table["inherit_velocity"], bool):
            raise where.error("inherit_velocity", f"= {table['inherit_velocity']!r} must be true or false")
        out["inherit_velocity"] = table["inherit_velocity"]
    return out


def _collider(scene_path: Path, index: int, table: Any) -> ColliderSpec:
    where = _Where(scene_path, f"collider {index}")
    table = _table(where, "collider", table)
    _check_keys(where, table, _COLLIDER_KEYS)
    mesh_path, mesh = _load_mesh(where, scene_path, table)
    name = table.get("name", mesh_path.stem)
    if not isinstance(name, str):
        raise where.error("name", f"= {name!r} must be a string")
    kwargs: dict[str, Any] = {}
    if "friction" in table:
        for k in ("static_friction", "dynamic_friction"):
            if k in table:
                raise where.error("friction", f"and {k} are both given; give one of them")
            kwargs[k] = _number(where, "friction", table["friction"])
    for k in ("static_friction", "dynamic_friction"):
        if k in table:
            kwargs[k] = _number(where, k, table[k])
    try:
        return ColliderSpec(
            name=name, vertices=mesh.vertices, faces=mesh.faces, matrix_world=_transform(where, table),
            source=f"{scene_path} [collider {index}]", **kwargs,
            animation=_animation(where, scene_path, table),
        )
    except OPDError as exc:
        raise InputError(f"{where}: {exc}") from None


def _force(scene_path: Path, index: int, table: Any):
    """One ``[[force]]`` table → :class:`~opd_core.solver.ForceField` (its fields are the keys)."""
    from .solver.force_fields import ForceField

    where = _Where(scene_path, f"force {index}")
    table = _table(where, "force", table)
    if "kind" not in table:
        raise where.error("kind", "is missing; give kind = \"wind\" or kind = \"point\"")
    for key in ("direction", "location"):
        if key in table:
            _numbers(where, key, table[key], (3,))
    force, _ = _settings(where, ForceField, table)
    return force


def scene_from_dict(data: Mapping[str, Any], path: str | os.PathLike[str] = "scene.toml") -> Scene:
    """Build a :class:`Scene` from parsed TOML; relative mesh paths resolve against ``path``."""
    path = Path(path)
    _, Ground, SolverSettings = _solver_classes()
    top = _Where(path, "top level")
    _check_keys(top, data, _TOP_KEYS)

    where = _Where(path, "solver")
    solver_table = dict(_table(where, "solver", data.get("solver", {})))
    frame_values = {k: solver_table.pop(k) for k in _FRAME_KEYS if k in solver_table}
    _check_keys(where, solver_table, tuple(_field_defaults(SolverSettings)) + _FRAME_KEYS)
    solver, _ = _settings(where, SolverSettings, solver_table)
    frame_start = int(_coerce_field(where, "frame_start", frame_values.get("frame_start", 1), 1))
    if "frames" in frame_values and "frame_end" in frame_values:
        raise where.error("frames", "and frame_end are both given; give one of them")
    if "frames" in frame_values:
        frames = int(_coerce_field(where, "frames", frame_values["frames"], 1))
        if frames < 1:
            raise where.error("frames", f"= {frames} must be >= 1")
        frame_end = frame_start + frames - 1
    else:
        frame_end = int(_coerce_field(where, "frame_end", frame_values.get("frame_end", frame_start + 47), 1))
        if frame_end < frame_start:
            raise where.error("frame_end", f"= {frame_end} is before frame_start = {frame_start}")

    ground = None
    if "ground" in data:
        ground, _ = _settings(_Where(path, "ground"), Ground, _table(_Where(path, "ground"), "ground", data["ground"]))

    skin_where = _Where(path, "skinning")
    skinning, _ = _settings(skin_where, SkinningSettings, _table(skin_where, "skinning", data.get("skinning", {})))

    raw_bodies = data.get("body", [])
    if not isinstance(raw_bodies, list) or not raw_bodies:
        raise InputError(f"{path}: no [[body]] tables; a scene needs at least one body with a mesh")
    names: set[str] = set()
    for b in raw_bodies:
        if isinstance(b, dict) and isinstance(b.get("name"), str):
            if b["name"].lower() in names:
                raise InputError(f"{path}: two bodies are named {b['name']!r}; give each body a unique name")
            names.add(b["name"].lower())
    bodies = [_body(path, i + 1, b, names) for i, b in enumerate(raw_bodies)]

    raw_colliders = data.get("collider", [])
    if not isinstance(raw_colliders, list):
        raise top.error("collider", "must be an array of tables ([[collider]])")
    colliders = [_collider(path, i + 1, c) for i, c in enumerate(raw_colliders)]
    raw_forces = data.get("force", [])
    if not isinstance(raw_forces, list):
        raise top.error("force", "must be an array of tables ([[force]])")
    forces = [_force(path, i + 1, f) for i, f in enumerate(raw_forces)]
    try:
        return Scene(
            solver=solver, bodies=tuple(bodies), ground=ground, colliders=tuple(colliders),
            forces=tuple(forces),
            frame_start=frame_start, frame_end=frame_end, skinning=skinning, source=str(path),
        )
    except OPDError as exc:
        raise InputError(f"{path}: {exc}") from None
