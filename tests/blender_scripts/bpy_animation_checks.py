"""Simulation inside an animated scene (issue 17), driven through the add-on in the ``bpy`` module.

Run by bpy_addon_checks.py after its own checks (the installed extension), in Debian's Blender
3.4 by tests/test_addon_blender34.py (the legacy add-on), or alone on the add-on of this checkout,
for development:

    python tests/blender_scripts/bpy_animation_checks.py WORKDIR [NAME ...]
    blender -b --python tests/blender_scripts/bpy_animation_checks.py -- WORKDIR --package opd [NAME ...]

Each check starts from an empty file with small meshes, few particles and short frame ranges,
bakes with the operators and compares what Blender then shows (the evaluated mesh, world space)
with what the scene's animation says or with the core's own output. The last stdout line is
``OPD-RESULT <json>`` when run alone.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import sys
import time
from typing import Any, Callable, Iterator

#: numpy, imported by :func:`run` once the add-on made it importable (Debian's Blender 3.4 has none)
np: Any = None
FPS = 24

#: name → function, in the order they run
CHECKS: dict[str, Callable[[], Any]] = {}
CTX: dict[str, Any] = {}


def check(name: str) -> Callable[[Callable[[], Any]], Callable[[], Any]]:
    def register(fn: Callable[[], Any]) -> Callable[[], Any]:
        CHECKS[name] = fn
        return fn
    return register


# ------------------------------------------------------------------ helpers
def bpy_() -> Any:
    import bpy

    return bpy


def fresh(frame_start: int, frame_end: int, gravity: tuple[float, float, float] = (0.0, 0.0, 0.0),
          substeps: int = 4) -> Any:
    """An empty file with the scene's range, fps, gravity and no ground."""
    bpy = bpy_()
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    scene.frame_start, scene.frame_end = frame_start, frame_end
    scene.frame_set(frame_start)
    s = scene.opd
    s.gravity, s.use_ground, s.substeps, s.iterations, s.output = gravity, False, substeps, 1, "SHAPE_KEYS"
    return scene


def keyframe_interpolation(kind: str) -> None:
    bpy_().context.preferences.edit.keyframe_new_interpolation_type = kind


def linear(*ids: Any) -> None:
    """Make every keyframe of ``ids`` linear (the preference does not reach keyframe_insert)."""
    for id_data in ids:
        for fc in CTX["output"]._fcurves(id_data, create=False) or []:
            for kp in fc.keyframe_points:
                kp.interpolation = "LINEAR"
            fc.update()


def ball(name: str, radius: float, location: tuple[float, float, float], particles: int = 40) -> Any:
    bpy = bpy_()
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2, radius=radius, location=location)
    obj = bpy.context.object
    obj.name = name
    obj.opd.role = "SOFT_BODY"
    obj.opd.num_candidate_centers = particles
    return obj


def box(name: str, size: tuple[float, float, float], location: tuple[float, float, float]) -> Any:
    bpy = bpy_()
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=location)
    obj = bpy.context.object
    obj.name = name
    obj.scale = size
    return obj


def world(obj: Any, frame: int) -> np.ndarray:
    """(V, 3) float64 world vertices of ``obj``'s evaluated mesh at ``frame``: what Blender shows."""
    bpy = bpy_()
    convert = CTX["convert"]
    bpy.context.scene.frame_set(frame)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = ev.to_mesh()
    local = convert.get_positions(mesh.vertices, len(mesh.vertices)).astype(np.float64)
    m = np.array(ev.matrix_world)
    ev.to_mesh_clear()
    return local @ m[:3, :3].T + m[:3, 3]


@contextlib.contextmanager
def modifiers_off(obj: Any, *names: str) -> Iterator[None]:
    mods = [obj.modifiers[n] for n in names]
    for m in mods:
        m.show_viewport = False
    try:
        yield
    finally:
        for m in mods:
            m.show_viewport = True


def frames_world(obj: Any, frames: range) -> np.ndarray:
    return np.stack([world(obj, f) for f in frames])


def size_of(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.ptp(points, axis=0)))


def inside_box(points: np.ndarray, corners: np.ndarray) -> float:
    """How deep (m) the deepest of ``points`` is inside the box whose world vertices are
    ``corners`` (a cube primitive, moved, turned and scaled: its axes are the corners' principal
    axes); 0 when none is inside."""
    centre = corners.mean(axis=0)
    _, _, axes = np.linalg.svd(corners - centre)
    half = np.abs((corners - centre) @ axes.T).max(axis=0)
    inside = half - np.abs((points - centre) @ axes.T)
    d = np.where((inside > 0).all(axis=1), inside.min(axis=1), 0.0)
    return float(d.max())


def bake(*names: str) -> float:
    bpy = bpy_()
    t = time.perf_counter()
    status = bpy.ops.opd.bake(objects=",".join(names))
    assert status == {"FINISHED"}, status
    return time.perf_counter() - t


def core_positions(scene: Any, bodies: list[Any], colliders: list[Any]) -> dict[str, np.ndarray]:
    """The core's own bake of the scene the add-on builds: {body: (F, V, 3) PC2 positions}."""
    import tempfile

    env, scene_build = CTX["env"], CTX["scene_build"]
    core_scene = scene_build.build_scene(scene, bodies, colliders)
    res = env.core_module("bake").bake(core_scene, tempfile.mkdtemp(prefix="opd_anim_ref_"))
    pc2 = env.core_module("pc2")
    return {b.name: pc2.read_pc2(res.pc2_paths[b.name]).positions for b in bodies}


# ------------------------------------------------------------------ the checks
@check("goal_properties_reach_the_core")
def _properties() -> str:
    """The panel's properties become the BodySpec's fields (goal group weights per vertex, the
    default outside it, the initial motion), and a missing goal group is an error naming it."""
    scene = fresh(1, 4)
    obj = ball("Props", 0.1, (0.0, 0.0, 0.5))
    group = obj.vertex_groups.new(name="Jiggle")
    group.add([0, 1, 2], 0.25, "REPLACE")
    o = obj.opd
    o.goal_default, o.goal_group, o.goal_stiffness, o.goal_damping = 0.75, "Jiggle", 0.3, 0.2
    o.inherit_velocity, o.initial_velocity, o.initial_angular_velocity = False, (1.0, 2.0, 3.0), (0.0, 0.0, 4.0)
    spec = CTX["scene_build"].body_spec(obj)
    w = np.asarray(spec.goal_weights)
    assert w.shape == (len(obj.data.vertices),) and np.allclose(w[:3], 0.25) and np.allclose(w[3:], 0.75), w[:5]
    assert abs(spec.goal_stiffness - 0.3) < 1e-6 and abs(spec.goal_damping - 0.2) < 1e-6
    assert spec.inherit_velocity is False and np.allclose(spec.velocity, (1, 2, 3))
    assert np.allclose(spec.angular_velocity, (0, 0, 4))
    assert spec.animation is not None and spec.animation.frames.tolist() == [1.0], \
        "goals on a still body hold it where it is (a one-row animation)"
    o.goal_group = "Missing"
    try:
        CTX["scene_build"].body_spec(obj)
        raise AssertionError("a missing goal group was accepted")
    except CTX["env"].core_module("errors").InputError as exc:
        message = str(exc)
    assert "Props" in message and "Missing" in message and "Jiggle" in message, message
    o.goal_default, o.goal_group = 0.0, ""
    assert CTX["scene_build"].body_spec(obj).animation is None, "a still body without goals has no animation"
    return message


@check("reading_tells_still_keyframed_and_deformed_objects_apart")
def _reading() -> str:
    """evaluated.read_objects: a still object, a keyframed one (matrix rows), a parented one,
    a shape-key-animated one (vertex rows, deformed) and one under a static Displace (deformed,
    but still); the frame before the start is read; the current frame and every switch of OPD's
    output are restored."""
    bpy = bpy_()
    evaluated = CTX["evaluated"]
    scene = fresh(2, 6)
    keyframe_interpolation("LINEAR")
    still = ball("Still", 0.1, (0.0, 0.0, 0.5))
    moved = ball("Moved", 0.1, (1.0, 0.0, 0.5))
    for f, x in ((1, 1.0), (6, 2.0)):
        moved.location.x = x
        moved.keyframe_insert("location", index=0, frame=f)
    linear(moved)
    child = ball("Child", 0.1, (0.0, 1.0, 0.5))
    child.parent = moved
    keyed = ball("Keyed", 0.1, (0.0, 2.0, 0.5))
    keyed.shape_key_add(name="Basis", from_mix=False)
    kb = keyed.shape_key_add(name="Bulge", from_mix=False)
    kb.data.foreach_set("co", (CTX["convert"].get_positions(kb.data, len(kb.data)) * 1.3).ravel())
    for f, v in ((1, 0.0), (6, 1.0)):
        kb.value = v
        kb.keyframe_insert("value", frame=f)
    displaced = ball("Displaced", 0.1, (0.0, 3.0, 0.5))
    disp = displaced.modifiers.new("Push", "DISPLACE")
    disp.strength = 0.05
    sub = displaced.modifiers.new("Smooth it", "SUBSURF")
    scene.frame_set(4)
    # a previous bake's output must not be read back: a planted OPD shape key at full value
    still.shape_key_add(name="Basis", from_mix=False)
    opd_key = still.shape_key_add(name=CTX["convert"].key_name(3), from_mix=False)
    opd_key.data.foreach_set("co", (CTX["convert"].get_positions(opd_key.data, len(opd_key.data)) + 1.0).ravel())
    opd_key.value = 1.0
    objs = [still, moved, child, keyed, displaced]
    t = time.perf_counter()
    got = evaluated.read_objects(scene, objs)
    seconds = time.perf_counter() - t
    kinds = {name: r.kind for name, r in got.items()}
    assert kinds == {"Still": "still", "Moved": "matrix", "Child": "matrix", "Keyed": "vertices",
                     "Displaced": "still"}, kinds
    deformed = {name: r.deformed for name, r in got.items()}
    assert deformed == {"Still": False, "Moved": False, "Child": False, "Keyed": True, "Displaced": True}, deformed
    r = got["Moved"]
    assert r.frames.tolist() == [1, 2, 3, 4, 5, 6] and r.start == 1, (r.frames, r.start)
    assert abs(r.matrices[0][0, 3] - 1.0) < 1e-6 and abs(r.matrix[0, 3] - 1.2) < 1e-6, r.matrices[:, 0, 3]
    assert got["Keyed"].rows is not None and got["Still"].rows is None
    assert np.allclose(got["Still"].vertices, CTX["convert"].mesh_vertices(still.data)), "OPD's key was read"
    assert len(got["Displaced"].vertices) == len(displaced.data.vertices), "read after the Subdivision"
    assert evaluated.cache_index(displaced) == 1 and got["Displaced"].deformers == ["Push (Displace)"]
    assert scene.frame_current == 4 and sub.show_viewport and not opd_key.mute, "not restored"
    assert got["Moved"].animation().matrix_world.shape == (6, 4, 4)
    assert got["Keyed"].animation().vertices.shape == (6, len(keyed.data.vertices), 3)
    return f"5 objects × 6 frames read in {seconds * 1000:.0f} ms"


@check("goal_one_follows_keyframes")
def _goal_one() -> str:
    """Goal weight 1 and goal stiffness 1 on a keyframed ball that travels and turns: the baked
    mesh Blender shows equals the animation within 0.1 % of its size at every frame."""
    scene = fresh(1, 24, gravity=(0.0, 0.0, -9.81))
    keyframe_interpolation("LINEAR")
    obj = ball("Follow", 0.1, (0.0, 0.0, 0.5))
    obj.opd.goal_default, obj.opd.goal_stiffness, obj.opd.stiffness = 1.0, 1.0, 0.2
    for f, x, z, turn in ((1, 0.0, 0.5, 0.0), (12, 0.6, 0.8, 1.5), (24, 1.2, 0.5, 3.0)):
        obj.location = (x, 0.0, z)
        obj.rotation_euler = (0.0, 0.3 * turn, turn)
        obj.keyframe_insert("location", frame=f)
        obj.keyframe_insert("rotation_euler", frame=f)
    linear(obj)
    frames = range(1, 25)
    want = frames_world(obj, frames)
    seconds = bake("Follow")
    got = frames_world(obj, frames)
    size = size_of(want[0])
    err = np.abs(got - want).max(axis=(1, 2)) / size
    assert err.max() < 1e-3, f"off the animation by {err.max() * 100:.3f} % of the size at frame {err.argmax() + 1}"
    assert "moving local space" in obj.opd.last_report, obj.opd.last_report
    return f"worst {err.max() * 100:.4f} % of {size:.3f} m over 24 frames; bake {seconds:.1f} s"


@check("goal_partial_lags_overshoots_settles")
def _goal_partial() -> str:
    """Goal weight 0.3 on a ball at rest that its keyframes move 0.5 m in 0.25 s and stop: it
    trails the animation, swings past it after the stop and settles onto it within 2 % of its
    size (inherit velocity off: it starts at rest)."""
    fresh(1, 72)
    keyframe_interpolation("LINEAR")
    obj = ball("Lag", 0.1, (0.0, 0.0, 0.5))
    o = obj.opd
    o.goal_default, o.goal_stiffness, o.goal_damping, o.stiffness, o.inherit_velocity = 0.3, 0.3, 0.2, 0.2, False
    for f, x in ((1, 0.0), (7, 0.5)):
        obj.location.x = x
        obj.keyframe_insert("location", index=0, frame=f)
    linear(obj)
    frames = range(1, 73)
    want = frames_world(obj, frames)
    seconds = bake("Lag")
    got = frames_world(obj, frames)
    size = size_of(want[0])
    offset = (got.mean(axis=1) - want.mean(axis=1))[:, 0] / size
    lag, over, settled = offset[2:7].min(), offset[7:30].max(), np.abs(offset[-10:]).max()
    assert lag < -0.01, f"does not lag while moving: {offset[:8]}"
    assert over > 0.01, f"does not overshoot after the stop: {offset[7:30]}"
    assert settled < 0.02, f"not settled over the last 10 frames: {offset[-10:]}"
    return (f"lag {lag * 100:.1f} %, overshoot {over * 100:.1f} %, last 10 frames within {settled * 100:.3g} % "
            f"of {size:.3f} m; bake {seconds:.1f} s")


def _bent_bar(name: str, arm_name: str) -> tuple[Any, Any]:
    """A bar (0.6 m along z, 16 rings) bent by a two-bone armature whose upper bone swings 0.8 rad
    and back while the armature object moves along y; parented to it, with a Subdivision after
    the Armature modifier."""
    import bmesh

    bpy = bpy_()
    bpy.ops.mesh.primitive_cylinder_add(vertices=12, radius=0.05, depth=0.6, location=(0.0, 0.0, 0.3))
    bar = bpy.context.object
    bar.name = name
    bm = bmesh.new()
    bm.from_mesh(bar.data)
    bmesh.ops.subdivide_edges(bm, edges=[e for e in bm.edges if abs(e.verts[0].co.z - e.verts[1].co.z) > 0.3],
                              cuts=15, use_grid_fill=True)
    bm.to_mesh(bar.data)
    bm.free()
    arm = bpy.data.objects.new(arm_name, bpy.data.armatures.new(arm_name))
    bpy.context.scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    lower = arm.data.edit_bones.new("lower")
    lower.head, lower.tail = (0.0, 0.0, 0.0), (0.0, 0.0, 0.3)
    upper = arm.data.edit_bones.new("upper")
    upper.head, upper.tail, upper.parent, upper.use_connect = (0.0, 0.0, 0.3), (0.0, 0.0, 0.6), lower, True
    bpy.ops.object.mode_set(mode="OBJECT")
    co = CTX["convert"].get_positions(bar.data.vertices, len(bar.data.vertices)) + np.array([0.0, 0.0, 0.3])
    z = co[:, 2]
    for bone in ("lower", "upper"):
        bar.vertex_groups.new(name=bone)
    bar.vertex_groups["lower"].add([int(i) for i in np.flatnonzero(z < 0.3)], 1.0, "REPLACE")
    bar.vertex_groups["upper"].add([int(i) for i in np.flatnonzero(z >= 0.3)], 1.0, "REPLACE")
    goal = bar.vertex_groups.new(name="Goal")
    for i, zi in enumerate(z):
        goal.add([i], float(np.clip(1.0 - (zi - 0.2) / 0.4, 0.0, 1.0)), "REPLACE")
    bar.parent = arm
    bar.location = (0.0, 0.0, 0.3)
    mod = bar.modifiers.new("Armature", "ARMATURE")
    mod.object = arm
    bar.modifiers.new("UserSubsurf", "SUBSURF").levels = 1
    pose = arm.pose.bones["upper"]
    pose.rotation_mode = "XYZ"
    keyframe_interpolation("BEZIER")
    for f, angle in ((1, 0.0), (8, 0.8), (16, 0.0)):
        pose.rotation_euler = (angle, 0.0, 0.0)
        pose.keyframe_insert("rotation_euler", frame=f)
    for f, y in ((1, 0.0), (16, 0.3)):
        arm.location.y = y
        arm.keyframe_insert("location", index=1, frame=f)
    bar.opd.role = "SOFT_BODY"
    bar.opd.num_candidate_centers = 60
    bar.opd.stiffness = 0.3
    bar.opd.goal_group = "Goal"
    bar.opd.goal_stiffness = 0.6
    return bar, arm


@check("armature_body_plays_without_double_deformation")
def _armature() -> str:
    """An armature-bent bar with goals, its armature object moving too: the bake is a point cache
    right after the Armature modifier (asked for shape keys, it says why not), the Subdivision
    after it still works, and the world vertices Blender shows are the core's output at every
    frame (no second deformation, no second transform)."""
    bpy = bpy_()
    scene = fresh(1, 30)
    bar, _ = _bent_bar("Bar", "Rig")
    try:  # a point cache needs a saved .blend: the error says why it is a point cache
        bpy.ops.opd.bake(objects="Bar")
        raise AssertionError("baked an armature-deformed body to shape keys in an unsaved file")
    except RuntimeError as exc:
        message = str(exc)
    assert "Bar" in message and "Armature" in message and "save the .blend" in message, message
    bpy.ops.wm.save_as_mainfile(filepath=os.path.join(CTX["work"], "armature.blend"))
    frames = range(1, 31)
    start_matrix = np.array(bar.matrix_world)  # at frame 1 (the file was saved there)
    ref = core_positions(scene, [bar], [])["Bar"].astype(np.float64)
    want = ref @ start_matrix[:3, :3].T + start_matrix[:3, 3]
    seconds = bake("Bar")
    report = bar.opd.last_report
    assert "point cache" in report and "Armature" in report and "second time" in report, report
    names = [m.name for m in bar.modifiers]
    assert names == ["Armature", CTX["convert"].MODIFIER_NAME, "UserSubsurf"], names
    dense = world(bar, 10)
    with modifiers_off(bar, "UserSubsurf"):
        got = frames_world(bar, frames)
        with modifiers_off(bar, CTX["convert"].MODIFIER_NAME):  # the armature's pose alone
            animated = world(bar, 8)
    assert len(dense) > len(got[0]), "the Subdivision after the cache does not apply"
    size = size_of(want[0])
    err = np.abs(got - want).max(axis=(1, 2)) / size
    assert err.max() < 1e-5, f"the shown mesh is off the core's output by {err.max():.2e} of its size"
    # and the soft top lags behind the armature's swing: it is simulated, not the animation
    lag = float(np.abs(got[7] - animated).max()) / size
    assert lag > 0.01, f"the top follows the armature exactly ({lag:.4f}): no jiggle"
    return (f"shown = core within {err.max():.1e} of {size:.2f} m over 30 frames; the top is "
            f"{lag * 100:.1f} % off the armature's pose at frame 8; bake {seconds:.1f} s; {report}")

@check("pins_follow_keyframes")
def _pins() -> str:
    """A pin group on a keyframed ball (no goals): the pinned top follows the keyframes, and the
    rest of the ball hangs from it."""
    fresh(1, 24, gravity=(0.0, 0.0, -9.81))
    obj = ball("Pinned", 0.1, (0.0, 0.0, 0.5))
    obj.opd.stiffness = 0.3
    co = CTX["convert"].get_positions(obj.data.vertices, len(obj.data.vertices))
    top = [int(i) for i in np.flatnonzero(co[:, 2] > 0.08)]
    obj.vertex_groups.new(name="Top").add(top, 1.0, "REPLACE")
    obj.opd.pin_group = "Top"
    for f, y in ((1, 0.0), (24, 0.6)):
        obj.location.y = y
        obj.keyframe_insert("location", index=1, frame=f)
    linear(obj)
    frames = range(1, 25)
    want = frames_world(obj, frames)
    seconds = bake("Pinned")
    got = frames_world(obj, frames)
    size = size_of(want[0])
    off = np.linalg.norm(got[:, top].mean(axis=1) - want[:, top].mean(axis=1), axis=1) / size
    travel = float(got[-1].mean(axis=0)[1] - got[0].mean(axis=0)[1])
    detail = (f"pinned top within {off.max() * 100:.2f} % of {size:.2f} m of the keyframes; the ball travelled "
              f"{travel:.2f} m of 0.6; bake {seconds:.1f} s")
    assert off.max() < 0.02 and travel > 0.4, detail
    return detail



@check("keyframed_cube_pushes_resting_ball")
def _paddle() -> str:
    """A keyframed cube collider moving at 10 m/s hits a soft ball at rest: the ball is pushed
    away and no vertex of it is ever inside the cube by more than 1 % of its size."""
    scene = fresh(1, 12, substeps=12)  # the default substeps
    keyframe_interpolation("LINEAR")
    target = ball("Target", 0.1, (0.0, 0.0, 0.0), particles=60)
    target.opd.stiffness = 0.5
    cube = box("Paddle", (0.2, 0.3, 0.3), (-0.3, 0.0, 0.0))
    cube.opd.role = "COLLIDER"
    for f in (1, 12):
        cube.location.x = -0.3 + 10.0 * (f - 1) / FPS
        cube.keyframe_insert("location", index=0, frame=f)
    linear(cube)
    seconds = bake("Target")
    frames = range(1, 13)
    got = frames_world(target, frames)
    size = size_of(got[0])
    depth = [inside_box(got[k], world(cube, f)) / size for k, f in enumerate(frames)]
    moved = float(got[-1].mean(axis=0)[0] - got[0].mean(axis=0)[0])
    speed = float(got[-1].mean(axis=0)[0] - got[-2].mean(axis=0)[0]) * FPS
    detail = (f"ball pushed {moved:.2f} m (last frame {speed:.1f} m/s); deepest vertex inside the cube "
              f"{max(depth) * 100:.3g} % of {size:.2f} m (frame {int(np.argmax(depth)) + 1}); bake {seconds:.1f} s")
    assert moved > 0.5 and speed > 5.0, detail
    assert max(depth) <= 0.01, detail
    return detail

@check("armature_swung_paddle_pushes_resting_ball")
def _swung() -> str:
    """The same with a deforming collider: a thin paddle bent round by an armature bone (a
    quarter turn in 2 frames, about 7 m/s where it meets the ball) hits a soft ball at rest: the
    ball is pushed away and no vertex is ever inside the paddle by more than 1 % of its size."""
    bpy = bpy_()
    scene = fresh(1, 12, substeps=12)
    target = ball("Target", 0.08, (0.3, 0.25, 0.0), particles=60)
    target.opd.stiffness = 0.5
    paddle = box("Paddle", (0.4, 0.04, 0.3), (0.3, 0.0, 0.0))
    paddle.opd.role = "COLLIDER"
    arm = bpy.data.objects.new("Swing", bpy.data.armatures.new("Swing"))
    scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    bone = arm.data.edit_bones.new("swing")
    bone.head, bone.tail, bone.roll = (0.0, 0.0, 0.0), (0.5, 0.0, 0.0), 0.0
    bpy.ops.object.mode_set(mode="OBJECT")
    paddle.vertex_groups.new(name="swing").add(list(range(len(paddle.data.vertices))), 1.0, "REPLACE")
    paddle.modifiers.new("Armature", "ARMATURE").object = arm
    pose = arm.pose.bones["swing"]
    pose.rotation_mode = "XYZ"
    for f, angle in ((1, 0.0), (3, 0.5 * np.pi)):
        pose.rotation_euler = (0.0, 0.0, angle)
        pose.keyframe_insert("rotation_euler", frame=f)
    linear(arm)
    reading = CTX["evaluated"].read_objects(scene, [], [paddle])["Paddle"]
    assert reading.kind == "vertices", reading.kind
    seconds = bake("Target")
    frames = range(1, 13)
    got = frames_world(target, frames)
    size = size_of(got[0])
    depth = [inside_box(got[k], world(paddle, f)) / size for k, f in enumerate(frames)]
    moved = float(np.linalg.norm(got[-1].mean(axis=0) - got[0].mean(axis=0)))
    detail = (f"paddle turns {'+' if world(paddle, 3)[:, 1].mean() > 0 else '-'}y; ball pushed {moved:.2f} m; "
              f"deepest vertex inside the paddle {max(depth) * 100:.3g} % of {size:.2f} m "
              f"(frame {int(np.argmax(depth)) + 1}); bake {seconds:.1f} s")
    assert moved > 0.2, detail
    assert max(depth) <= 0.01, detail
    return detail



@check("box_rides_a_keyframed_platform")
def _platform() -> str:
    """A soft box on a keyframed platform that slides 1 m in 1 s (friction 0.8) travels with it
    within 5 %, and does not sink into it."""
    fresh(1, 30, gravity=(0.0, 0.0, -9.81))
    keyframe_interpolation("BEZIER")
    platform = box("Platform", (1.2, 0.8, 0.1), (0.0, 0.0, 0.0))
    platform.opd.role = "COLLIDER"
    platform.opd.friction = 0.8
    for f, x in ((1, 0.0), (25, 1.0)):
        platform.location.x = x
        platform.keyframe_insert("location", index=0, frame=f)
    rider = box("Rider", (0.2, 0.2, 0.2), (0.0, 0.0, 0.05 + 0.1 + 0.002))
    rider.opd.role = "SOFT_BODY"
    rider.opd.num_candidate_centers = 40
    rider.opd.friction, rider.opd.stiffness = 0.8, 0.8
    seconds = bake("Rider")
    got = frames_world(rider, range(1, 31))
    travel = float(got[24].mean(axis=0)[0] - got[0].mean(axis=0)[0])
    after = float(got[-1].mean(axis=0)[0] - got[0].mean(axis=0)[0])
    lowest = float(got[:, :, 2].min())
    detail = (f"travelled {travel:.3f} m in 1 s with the platform's 1 m ({after:.3f} m at frame 30); lowest "
              f"vertex z = {lowest:.4f} (platform top 0.05); bake {seconds:.1f} s")
    assert abs(travel - 1.0) <= 0.05, detail
    assert lowest > 0.05 - 0.01 * 0.2 * 3 ** 0.5, detail
    return detail


@check("keyframed_velocity_is_inherited_headless")
def _inherit() -> str:
    """A ball keyframed moving at 3 m/s up to the start frame keeps 3 m/s after it (gravity off);
    baked by the headless script opd_bake.py (point cache, saved)."""
    import runpy

    bpy = bpy_()
    fresh(10, 20)
    keyframe_interpolation("LINEAR")
    obj = ball("Thrown", 0.1, (0.0, 0.0, 0.5))
    obj.opd.stiffness = 1.0
    for f in (1, 10):
        obj.location.x = 3.0 * (f - 1) / FPS
        obj.keyframe_insert("location", index=0, frame=f)
    linear(obj)
    bpy.ops.wm.save_as_mainfile(filepath=os.path.join(CTX["work"], "thrown.blend"))
    saved = sys.argv
    sys.argv = ["blender", "--", "--objects", "Thrown", "--output", "pc2", "--save"]
    t = time.perf_counter()
    try:
        runpy.run_path(CTX["script"], run_name="__main__")
    finally:
        sys.argv = saved
    seconds = time.perf_counter() - t
    assert obj.modifiers[0].name == CTX["convert"].MODIFIER_NAME, [m.name for m in obj.modifiers]
    got = frames_world(obj, range(10, 21))
    v = np.diff(got.mean(axis=1), axis=0) * FPS
    err = np.abs(v - [3.0, 0.0, 0.0]).max()
    assert err < 0.03, f"velocity after the start frame {v[:, 0]} m/s, not 3"
    return f"{v[:, 0].min():.4f}..{v[:, 0].max():.4f} m/s over frames 10-20; script {seconds:.1f} s"


# ------------------------------------------------------------------ running
def run(record: Callable[[str], Callable[[Callable[[], Any]], None]], results: dict[str, Any], package: str,
        work: str, only: list[str] | None = None) -> None:
    """Run the checks (``only`` some) with ``record`` (bpy_addon_checks.check) on the add-on
    ``package``."""
    CTX["env"] = importlib.import_module(f"{package}.env")
    CTX["env"].ensure_dependencies()  # numpy first: the other modules need it
    global np
    np = importlib.import_module("numpy")
    for mod in ("convert", "evaluated", "scene_build", "output"):
        CTX[mod] = importlib.import_module(f"{package}.{mod}")
    CTX["work"] = work
    CTX["script"] = os.path.join(os.path.dirname(CTX["env"].__file__), "opd_bake.py")
    os.makedirs(work, exist_ok=True)
    prefs = bpy_().context.preferences.edit
    interpolation = prefs.keyframe_new_interpolation_type
    try:
        for name, fn in CHECKS.items():
            if only and name not in only:
                continue
            t = time.perf_counter()
            record(name)(fn)
            results["timings"][f"anim:{name}"] = time.perf_counter() - t
    finally:
        prefs.keyframe_new_interpolation_type = interpolation


def main() -> None:
    """Alone, or in Blender 3.4: see :mod:`check_runner`."""
    import sys

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # (Blender does not add it)
    import check_runner

    check_runner.main(run)


if __name__ == "__main__":
    main()
