"""Objects as the animated scene shows them, read frame by frame from the evaluated depsgraph.

A soft body or a collider can move in three ways, and :func:`read_objects` tells which from
what Blender evaluates (no guessing from keyframes, drivers, parents or constraints):

- **still**: neither its ``matrix_world`` nor its evaluated mesh changes over the frames read;
- **matrix**: only ``matrix_world`` changes (keyframes, parents, constraints): the core gets
  one matrix per frame (``Animation(matrix_world=...)``);
- **vertices**: the evaluated mesh changes (an armature, shape keys, any deforming modifier):
  the core gets the world vertices of every frame (``Animation(vertices=...)``).

What a body's simulation starts from, and where its bake plays, is the mesh *after its
leading deforming modifiers* (:func:`cache_index`): the modifiers in front that keep the mesh's
vertices (Armature, Lattice, Hook, Displace, Shrinkwrap, ...) shape the body and its goals; OPD's
Mesh Cache goes right after them and overwrites their result, and the rest of the stack
(Subdivision, Solidify, Geometry Nodes, ...) applies on top of the simulated mesh. While
reading, those later modifiers, OPD's own Mesh Cache and OPD's shape keys are switched off (a
previous bake must not feed back) and switched on again afterwards. Colliders are read through
their whole stack: what they look like is what bodies collide with.

A body whose evaluated mesh differs from its own mesh at any frame read (``deformed``) cannot
take shape keys as output (they sit under the modifiers, which would deform the simulated mesh
again): :mod:`.bake_job` gives it a point cache after those modifiers and says so.

Cheap on purpose: ``matrix_world`` is read every frame; the mesh only for objects that have
something that can deform it (a modifier or a shape key of the user's), through the
``position`` attribute (:func:`.convert.evaluated_positions`); its rows are kept only from the
first frame that differs from the start frame (a still 100k-vertex body keeps one copy, not one
per frame), and for a body without goals or pins only at the frame before the start and the
start (all its animation serves then is the motion it inherits). ``bench/bench_blender.py
--reading`` measures the cost: in bpy 5.0.1, over 250 frames, 0.03 ms per frame for a keyframed
8k-vertex body, 0.2 ms for a 100k one, 0.7 and 8.5 ms with an armature deforming them, of which
``frame_set`` alone (what playing the scene costs) is 0.5 and 6.4 ms (medians, a quiet machine;
about twice that with its two cores shared).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from . import convert, env
from .stack import cache_index, can_deform, deformers, is_opd_key, is_opd_modifier, user_modifiers

#: Motion below this fraction of an object's size is no motion (float noise of an evaluation).
STILL_TOLERANCE = 1e-6


class _Switched:
    """Turns off, while reading, what must not reach the simulation: OPD's Mesh Cache and
    shape keys on every object, and a body's modifiers after its cache position; restores them."""

    def __init__(self) -> None:
        self._mods: list[Any] = []
        self._keys: list[Any] = []

    def exclude(self, obj: Any, body: bool) -> None:
        cut = cache_index(obj) if body else None
        for i, mod in enumerate(user_modifiers(obj)):
            if cut is not None and i >= cut and mod.show_viewport:
                self._mods.append(mod)
        self._mods += [m for m in obj.modifiers if is_opd_modifier(m) and m.show_viewport]
        keys = getattr(obj.data, "shape_keys", None)
        if keys is not None:
            self._keys += [kb for kb in keys.key_blocks if is_opd_key(kb.name) and not kb.mute]

    def __enter__(self) -> "_Switched":
        for mod in self._mods:
            mod.show_viewport = False
        for kb in self._keys:
            kb.mute = True
        return self

    def __exit__(self, *exc: Any) -> None:
        for mod in self._mods:
            mod.show_viewport = True
        for kb in self._keys:
            kb.mute = False


# ------------------------------------------------------------------ what was read
@dataclass
class Reading:
    """One object over the frames read.

    Attributes
    ----------
    name : str
    vertices : (V, 3) float64
        Its evaluated mesh at the start frame, local coordinates (a body's: before its cache).
    faces : (T, 3) int64
    frames : (F,) float64
        The scene frames read (the start frame and the frame before it included).
    matrices : (F, 4, 4) float64
        ``matrix_world`` at each frame.
    start : int
        Index of the start frame in ``frames``.
    rows : (R, V, 3) float32 or None
        The evaluated local vertices at the frames ``rows_at``; None when they equal ``vertices``
        at every frame.
    rows_at : (R,) int
        Indices into ``frames`` of ``rows``: every frame, or only the frame before the start and
        the start for a body that has neither goals nor pins (its rows serve only the motion it
        inherits; 100k vertices × 250 frames would be 600 MB for the core).
    deformed : bool
        The evaluated mesh differs from the object's own mesh at some frame (a body's output must
        then play after the modifiers that deform it).
    deformers : list[str]
        What can deform it (for messages).
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    frames: np.ndarray
    matrices: np.ndarray
    start: int
    rows: np.ndarray | None = None
    rows_at: np.ndarray | None = None
    deformed: bool = False
    deformers: list[str] = field(default_factory=list)

    @property
    def matrix(self) -> np.ndarray:
        """``matrix_world`` at the start frame."""
        return self.matrices[self.start]

    @property
    def kind(self) -> str:
        """``"still"``, ``"matrix"`` or ``"vertices"`` (see the module docstring)."""
        if self.rows is not None:
            return "vertices"
        return "matrix" if matrices_move(self.matrices, self.vertices) else "still"

    def world_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """(frames (R,), world vertices (R, V, 3) float64) of a deforming object."""
        assert self.rows is not None and self.rows_at is not None
        out = np.empty(self.rows.shape)
        for k, f in enumerate(self.rows_at):
            to_world(self.matrices[f], self.rows[k], out[k])
        return self.frames[self.rows_at], out

    def animation(self, hold: bool = False) -> Any:
        """The core's ``Animation`` of this object, or None when it is still (a one-row animation
        at the start frame with ``hold``: goals on a still body hold it where it is)."""
        anim_cls = env.core_module("animation").Animation
        kind = self.kind
        if kind == "vertices":
            frames, rows = self.world_rows()
            return anim_cls(frames, vertices=rows, source=f"{self.name}: animation")
        if kind == "matrix":
            return anim_cls(self.frames, matrix_world=self.matrices, source=f"{self.name}: animation")
        if hold:
            return anim_cls(self.frames[self.start:self.start + 1], matrix_world=self.matrices[self.start:self.start + 1],
                            source=f"{self.name}: still")
        return None

    def output_matrices(self) -> np.ndarray | None:
        """For a deforming body whose ``matrix_world`` moves too: the matrices of the frames from
        the start on. The core writes such a body in the local space of its start matrix, but
        Blender shows each frame through that frame's matrix: :mod:`.bake_job` maps each baked
        frame into it (else the motion would be applied twice). None when nothing needs it."""
        if self.kind != "vertices" or not matrices_move(self.matrices, self.vertices):
            return None
        return self.matrices[self.start:]


def to_world(matrix: np.ndarray, local: np.ndarray, out: np.ndarray) -> None:
    """``out`` (V, 3) float64 = ``matrix`` (4, 4) applied to ``local`` (V, 3), column by column
    (three times faster than a matmul of float32 rows here: the time is memory traffic)."""
    local = np.asarray(local, dtype=np.float64)  # (numpy 1.x would multiply float32 rows in float32)
    for a in range(3):
        col = out[:, a]
        np.multiply(local[:, 0], matrix[a, 0], out=col)
        col += local[:, 1] * matrix[a, 1]
        col += local[:, 2] * matrix[a, 2]
        col += matrix[a, 3]


def matrices_move(matrices: np.ndarray, vertices: np.ndarray) -> bool:
    """Whether the matrices move the mesh's bounding box by more than :data:`STILL_TOLERANCE` of
    its size."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    world = np.einsum("fab,cb->fca", matrices[:, :3, :3], corners) + matrices[:, None, :3, 3]
    size = float(np.linalg.norm(np.ptp(world[0], axis=0))) or 1.0
    return bool(np.abs(world - world[:1]).max() > STILL_TOLERANCE * size)


# ------------------------------------------------------------------ what the bake writes
def output_choices(readings: dict[str, Reading], names: list[str],
                   scene_output: str) -> tuple[dict[str, str], dict[str, str]]:
    """({body: "SHAPE_KEYS" or "POINT_CACHE"}, {body: why, in words, where it is not plain}).

    A body whose evaluated mesh is deformed (an armature, shape keys, a deforming modifier) plays
    its bake as a point cache right after the modifiers that deform it, which it overwrites:
    shape keys sit under the modifiers, which would deform the simulated mesh a second time. A
    body whose object moves (keyframes, parents, constraints) is written in the object's local
    space of every frame, so the motion is not applied twice either."""
    outputs, notes = {}, {}
    for name in names:
        r = readings[name]
        mode = scene_output
        if r.deformed:
            what = ", ".join(r.deformers) or "its modifiers"
            them = "it" if len(r.deformers) == 1 else "them"
            if mode == "SHAPE_KEYS":
                mode = "POINT_CACHE"
                notes[name] = (f"deformed by {what}, so it plays as a point cache after {them} (shape keys "
                               f"would be deformed a second time)")
            else:
                notes[name] = f"deformed by {what}: the point cache plays after {them}"
        elif r.kind == "matrix":
            notes[name] = "its object moves: the frames are in its moving local space"
        outputs[name] = mode
    return outputs, notes


def frames_in_moving_space(positions: np.ndarray, matrices: np.ndarray) -> np.ndarray:
    """(F, V, 3) float32: baked ``positions`` (local to ``matrices[0]``, the start frame's) in the
    local space of each frame's matrix (:meth:`Reading.output_matrices`)."""
    pos = np.asarray(positions, dtype=np.float64)
    maps = np.linalg.inv(matrices[:len(pos)]) @ matrices[0]
    out = np.einsum("fab,fvb->fva", maps[:, :3, :3], pos) + maps[:, None, :3, 3]
    return out.astype(np.float32)


def read_order(frame_start: int, frame_end: int) -> list[int]:
    """The frames to read, the start frame first (every other frame is compared with it): the
    frame before the start (the motion arriving at the start: inherited velocity) through the
    end."""
    return [frame_start, frame_start - 1] + list(range(frame_start + 1, frame_end + 1))


class _Reader:
    """Collects one object's frames (see :func:`read_objects`); ``keep`` the rows (indices into
    the sorted frames) whose vertices are kept, None for all."""

    def __init__(self, obj: Any, body: bool, frame_count: int, keep: list[int] | None) -> None:
        self.obj, self.body = obj, body
        self.name = obj.name
        self.per_frame = can_deform(obj, whole_stack=not body)
        self.count = len(obj.data.vertices) if body else -1
        self.matrices = np.zeros((frame_count, 4, 4))
        self.keep = list(range(frame_count)) if keep is None else sorted(keep)
        self.slot = {row: k for k, row in enumerate(self.keep)}
        self.seen: list[int] = []  # rows read so far
        self.first: np.ndarray | None = None
        self.faces: np.ndarray | None = None
        self.rows: np.ndarray | None = None  # (len(keep), V, 3) float32, from the first frame that differs
        self.moved = 0.0  # largest deviation of a frame's local vertices from the first's
        self.off_base = 0.0  # ... and from the object's own mesh (bodies)
        self.base = convert.mesh_vertices(obj.data).astype(np.float32) if body else None

    def _check_count(self, n: int) -> None:
        errors = env.core_module("errors")
        if self.count < 0:
            self.count = n
        elif n != self.count and self.body:
            before = [m.name for m in user_modifiers(self.obj)[:cache_index(self.obj)]]
            raise errors.InputError(
                f"{self.name}: the modifiers OPD simulates after ({', '.join(before)}) change the vertex "
                f"count ({self.count} → {n}); move the ones that add or remove vertices below the "
                f"deforming ones")
        elif n != self.count:
            raise errors.InputError(
                f"{self.name}: the evaluated mesh changes its vertex count over the frames ({self.count} "
                f"→ {n}); a collider must keep its vertices: apply or remove the modifier that changes them")

    def _first_mesh(self, ev: Any) -> None:
        mesh = ev.to_mesh()
        try:
            n = len(mesh.vertices)
            self._check_count(n)
            if n == 0 or len(mesh.polygons) == 0:
                raise env.core_module("errors").InputError(
                    f"{self.name}: the evaluated mesh has no faces; OPD needs a surface mesh")
            self.first = convert.get_positions(mesh.vertices, n)
            self.faces = convert.mesh_triangles(mesh)
        finally:
            ev.to_mesh_clear()

    def _deviate(self, co: np.ndarray) -> None:
        if self.base is not None:
            self.off_base = max(self.off_base, float(np.abs(co - self.base).max()))

    def take(self, row: int, ev: Any, first: bool) -> None:
        self.matrices[row] = convert.matrix_to_array(ev.matrix_world)
        self.seen.append(row)
        if first:
            self._first_mesh(ev)
            assert self.first is not None
            self._deviate(self.first)
            return
        if not self.per_frame or self.first is None:
            return
        co = convert.evaluated_positions(ev)
        self._check_count(co.shape[0])
        if self.rows is None:
            if np.array_equal(co, self.first):
                return
            self.rows = np.empty((len(self.keep),) + self.first.shape, dtype=np.float32)
            for earlier in self.seen[:-1]:  # every frame read before equals the first
                if earlier in self.slot:
                    self.rows[self.slot[earlier]] = self.first
        if row in self.slot:
            self.rows[self.slot[row]] = co
        self.moved = max(self.moved, float(np.abs(co - self.first).max()))
        self._deviate(co)

    def finish(self, frames: np.ndarray, start: int) -> Reading:
        assert self.first is not None and self.faces is not None
        first = self.first.astype(np.float64)
        tol = STILL_TOLERANCE * (float(np.linalg.norm(np.ptp(first, axis=0))) or 1.0)
        moving = self.moved > tol
        return Reading(self.name, first, self.faces, frames, self.matrices, start,
                       self.rows if moving else None, np.array(self.keep) if moving else None,
                       self.off_base > tol, deformers(self.obj) if self.body else [])


def read_objects(scene: Any, bodies: Sequence[Any], colliders: Sequence[Any] = (),
                 frames: Sequence[int] | None = None, all_rows: Sequence[str] | None = None) -> dict[str, Reading]:
    """Read ``bodies`` (soft-body objects) and ``colliders`` over ``frames`` (default
    :func:`read_order` of the scene's range; the first is the start frame) in one pass of
    ``frame_set``; the scene's current frame and every switch are restored.

    ``all_rows`` names the bodies whose evaluated vertices are kept at every frame (goals and
    pins follow them); the others keep only the frame before the start and the start (the motion
    they inherit). Default: every body. Colliders keep every frame."""
    import bpy

    order = list(frames) if frames is not None else read_order(int(scene.frame_start), int(scene.frame_end))
    rows_of = {f: k for k, f in enumerate(sorted(set(order)))}
    frame_values = np.array(sorted(rows_of), dtype=np.float64)
    start = order[0]
    short = [rows_of[f] for f in (start - 1, start) if f in rows_of]
    readers = [_Reader(o, True, len(rows_of), None if all_rows is None or o.name in all_rows else short)
               for o in bodies]
    readers += [_Reader(o, False, len(rows_of), None) for o in colliders]
    switched = _Switched()
    for r in readers:
        switched.exclude(r.obj, r.body)
        r.obj.data.update_tag()  # edits through foreach_set are not tagged by themselves
    current, subframe = int(scene.frame_current), float(scene.frame_subframe)
    try:
        with switched:
            depsgraph = bpy.context.evaluated_depsgraph_get()
            for i, f in enumerate(order):
                scene.frame_set(f)
                for r in readers:
                    r.take(rows_of[f], r.obj.evaluated_get(depsgraph), i == 0)
    finally:
        scene.frame_set(current, subframe=subframe)
    return {r.name: r.finish(frame_values, rows_of[start]) for r in readers}


def read_start(scene: Any, objs: Sequence[Any]) -> dict[str, Reading]:
    """``objs`` (soft bodies) at the scene's start frame only: what shapes their particles."""
    return read_objects(scene, objs, (), frames=[int(scene.frame_start)])

