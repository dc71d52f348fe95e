"""The README's jiggle demo inside the ``bpy`` module: a soft tower bent by a keyframed armature,
its lower part held to the armature's pose by goals, its top free: the top lags behind the swing,
overshoots when the armature stops, and settles. Saves ``jiggle.blend`` and ``jiggle.png``, a
3 × 2 grid of rendered frames at 960 × 540 each (the armature's pose without OPD drawn as a grey
wireframe beside the simulated tower, the frame number stamped in the corner).

    python scripts/demo_jiggle.py dist/opd-<version>-<platform>.zip OUT_DIR [--frames 72]

Uses the same isolated Blender user folder as scripts/demo_blender.py (OUT_DIR/blender-user) and
renders with Workbench.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

WIDTH, HEIGHT = 960, 540
#: Frames shown: the swing one way, the other way, the stop, the overshoot, the swing back, settled.
PICKS = (8, 16, 24, 30, 38, 72)
STIFFNESS, GOAL_STIFFNESS, GOAL_DAMPING, GOAL_TOP = 0.2, 1.0, 0.1, 0.05


def tower(bpy, np, name):
    """A rounded tower 1 m tall, 0.3 m wide (28 rings), smooth shaded, its origin at its foot."""
    import bmesh

    mesh = bpy.data.meshes.new(name)
    bm = bmesh.new()
    bmesh.ops.create_cone(bm, cap_ends=True, segments=20, radius1=0.15, radius2=0.15, depth=1.0)
    bmesh.ops.subdivide_edges(bm, edges=[e for e in bm.edges if abs(e.verts[0].co.z - e.verts[1].co.z) > 0.5],
                              cuts=27, use_grid_fill=True)
    for v in bm.verts:
        v.co.z += 0.5
        if v.co.z > 0.85:  # a rounded top
            v.co.x *= float(np.sqrt(max(1.0 - ((v.co.z - 0.85) / 0.16) ** 2, 0.05)))
            v.co.y *= float(np.sqrt(max(1.0 - ((v.co.z - 0.85) / 0.16) ** 2, 0.05)))
    bm.to_mesh(mesh)
    bm.free()
    for poly in mesh.polygons:
        poly.use_smooth = True
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def rig(bpy, scene, frames):
    """Three bones up the tower; the lowest swings the tower ±0.45 rad about x and stops at frame 24."""
    arm = bpy.data.objects.new("Rig", bpy.data.armatures.new("Rig"))
    scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    parent = None
    for k, (lo, hi) in enumerate(((0.0, 0.35), (0.35, 0.7), (0.7, 1.0))):
        bone = arm.data.edit_bones.new(f"bone{k}")
        bone.head, bone.tail = (0.0, 0.0, lo), (0.0, 0.0, hi)
        if parent is not None:
            bone.parent, bone.use_connect = parent, True
        parent = bone
    bpy.ops.object.mode_set(mode="OBJECT")
    for k, (f, angle) in enumerate(((1, 0.0), (8, 0.45), (16, -0.45), (24, 0.0))):
        for b, share in (("bone0", 0.6), ("bone1", 0.4)):
            pose = arm.pose.bones[b]
            pose.rotation_mode = "XYZ"
            pose.rotation_euler = (share * angle, 0.0, 0.0)
            pose.keyframe_insert("rotation_euler", frame=f)
    return arm


def skin(np, obj, arm):
    """Vertex groups per bone (linear blend across the joints), an Armature modifier, parented."""
    n = len(obj.data.vertices)
    co = np.empty(3 * n, dtype=np.float32)
    obj.data.vertices.foreach_get("co", co)
    z = co.reshape(n, 3)[:, 2]
    centres = np.array([0.175, 0.525, 0.85])
    w = np.clip(1.0 - np.abs(z[:, None] - centres[None, :]) / 0.35, 0.0, 1.0)
    w /= w.sum(axis=1, keepdims=True)
    for k in range(3):
        group = obj.vertex_groups.new(name=f"bone{k}")
        for i in np.flatnonzero(w[:, k] > 0):
            group.add([int(i)], float(w[i, k]), "REPLACE")
    obj.parent = arm
    obj.modifiers.new("Armature", "ARMATURE").object = arm
    return z


def tip_offsets(bpy, np, scene, body, ghost, frames):
    """How far the simulated tower's top is from the armature's pose: the most while it swings,
    after it stops, and at the end (cm)."""
    def top(obj):
        ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        mesh = ev.to_mesh()
        co = np.empty(3 * len(mesh.vertices), dtype=np.float32)
        mesh.vertices.foreach_get("co", co)
        ev.to_mesh_clear()
        co = co.reshape(-1, 3)
        m = np.array(ev.matrix_world)
        return (co[co[:, 2] > co[:, 2].max() - 0.05] @ m[:3, :3].T + m[:3, 3]).mean(axis=0)

    ghost.modifiers["Wire"].show_viewport = False
    body.modifiers["Smooth"].show_viewport = False
    off = []
    for f in range(1, frames + 1):
        scene.frame_set(f)
        off.append(100.0 * float(np.linalg.norm(top(body) - top(ghost))))
    ghost.modifiers["Wire"].show_viewport = True
    body.modifiers["Smooth"].show_viewport = True
    scene.frame_set(1)
    return (f"the top is up to {max(off[:24]):.1f} cm off the armature's pose while it swings, up to "
            f"{max(off[24:]):.1f} cm after it stops at frame 24, {off[-1]:.2f} cm at frame {frames}")


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("zip")
    parser.add_argument("out", type=Path)
    parser.add_argument("--frames", type=int, default=72)
    parser.add_argument("--dev", action="store_true", help="use the add-on of this checkout, not the zip")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("BLENDER_USER_RESOURCES", str((args.out / "blender-user").resolve()))

    import bpy
    import numpy as np

    if args.dev:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
        import blender_addon

        blender_addon.register()
    bpy.ops.wm.read_userpref()
    if not hasattr(bpy.ops.opd, "bake") or not hasattr(bpy.types.Object, "opd"):
        bpy.ops.extensions.package_install_files(filepath=str(Path(args.zip).resolve()), repo="user_default",
                                                 enable_on_install=True)
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = 24
    scene.frame_start, scene.frame_end = 1, args.frames
    arm = rig(bpy, scene, args.frames)
    body = tower(bpy, np, "Tower")
    z = skin(np, body, arm)
    goal = body.vertex_groups.new(name="Goal")  # held below, loosely at the top
    for i, zi in enumerate(z):
        goal.add([i], float(np.clip((0.8 - zi) / 0.45, GOAL_TOP, 1.0)), "REPLACE")
    body.modifiers.new("Smooth", "SUBSURF").levels = 1  # plays on top of the simulated mesh
    o = body.opd
    o.role = "SOFT_BODY"
    o.stiffness, o.damping = STIFFNESS, 0.02
    o.goal_group, o.goal_stiffness, o.goal_damping = "Goal", GOAL_STIFFNESS, GOAL_DAMPING
    o.num_candidate_centers = 200
    scene.opd.use_ground = False  # the tower stands on its goals; no ground contact at its foot
    ghost = tower(bpy, np, "Armature pose")  # what the armature alone would show
    skin(np, ghost, arm)
    wire = ghost.modifiers.new("Wire", "WIREFRAME")
    wire.thickness, wire.use_replace = 0.006, True
    ghost.color = (0.15, 0.15, 0.15, 1.0)
    blend = (args.out / "jiggle.blend").resolve()
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))  # the point cache goes next to it
    t = time.perf_counter()
    bpy.ops.opd.bake(objects="Tower")
    print(f"demo: jiggle baked {args.frames} frames in {time.perf_counter() - t:.1f} s; {o.last_report}", flush=True)
    print("demo: " + tip_offsets(bpy, np, scene, body, ghost, args.frames), flush=True)

    bpy.ops.mesh.primitive_plane_add(size=6.0, location=(0.0, 0.0, 0.0))
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(cam)
    cam.location = (3.2, 0.0, 0.58)
    cam.rotation_euler = (1.5707963 - 0.02, 0.0, 1.5707963)
    cam.data.lens = 48
    scene.camera = cam
    shading = scene.display.shading
    shading.light, shading.color_type = "STUDIO", "OBJECT"
    body.color = (0.95, 0.45, 0.12, 1.0)
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = WIDTH, HEIGHT, 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGB"
    scene.render.film_transparent = False
    scene.world = bpy.data.worlds.new("Sky")
    scene.world.color = (0.55, 0.62, 0.7)
    scene.render.stamp_background = (0.0, 0.0, 0.0, 0.7)
    scene.render.use_stamp, scene.render.use_stamp_note = True, True
    for flag in ("date", "time", "render_time", "camera", "lens", "scene", "filename", "memory", "hostname",
                 "marker", "frame_range", "sequencer_strip", "time_code"):
        if hasattr(scene.render, f"use_stamp_{flag}"):
            setattr(scene.render, f"use_stamp_{flag}", False)
    scene.render.use_stamp_frame = True
    scene.render.stamp_note_text = "OPD jiggle: orange = simulated, wire = the armature's pose"
    scene.render.stamp_font_size = 20
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    tiles = []
    t = time.perf_counter()
    for f in PICKS:
        scene.frame_set(min(f, args.frames))
        path = (args.out / f"jiggle_{f:04d}.png").resolve()
        scene.render.filepath = str(path)
        bpy.ops.render.render(write_still=True)
        img = bpy.data.images.load(str(path))
        tile = np.empty(WIDTH * HEIGHT * 4, dtype=np.float32)
        img.pixels.foreach_get(tile)
        tiles.append(tile.reshape(HEIGHT, WIDTH, 4))
        bpy.data.images.remove(img)
    cols = 3
    rows = (len(tiles) + cols - 1) // cols
    grid = np.ones((rows * HEIGHT, cols * WIDTH, 4), dtype=np.float32)
    for k, tile in enumerate(tiles):
        r, c = divmod(k, cols)
        y0 = (rows - 1 - r) * HEIGHT  # image rows run bottom-up
        grid[y0:y0 + HEIGHT, c * WIDTH:(c + 1) * WIDTH] = tile
    out_img = bpy.data.images.new("jiggle", width=cols * WIDTH, height=rows * HEIGHT)
    out_img.pixels.foreach_set(grid.ravel())
    out_img.filepath_raw = str((args.out / "jiggle.png").resolve())
    out_img.file_format = "PNG"
    out_img.save()
    print(f"demo: rendered frames {list(PICKS)} at {WIDTH}×{HEIGHT} in {time.perf_counter() - t:.1f} s; wrote "
          f"{blend} and {args.out / 'jiggle.png'}", flush=True)
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
