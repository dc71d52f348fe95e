#!/usr/bin/env python3
"""End-to-end benchmark inside Blender: the bunny dropped on a ground, 100 frames; and the cost
of reading an animated scene (``--reading``).

    python bench/bench_blender.py [--frames 100] [--json out.json]
    python bench/bench_blender.py --reading [--frames 250] [--repeats 3] [--json out.json]

Runs two child processes with the ``bpy`` module (5.0.1), both using the add-on from this
checkout and the same fresh numba cache folder:

1. **cold**: empty numba cache: the first bake pays the JIT compile;
2. **warm**: the same cache: what every later Blender session pays.

In each, OPD's bake is timed from calling ``bpy.ops.opd.bake`` to the shape keys being written,
and (in the warm run) Blender's built-in Soft Body is timed on the same mesh over the same frames,
with a collision plane as its ground, in the same process. The bunny's height before and after
shows whether a body kept its shape.

``--reading`` measures what a bake of an animated scene adds before it starts
(``blender_addon.evaluated.read_objects``: ``frame_set`` over the bake's frames, reading every
body's and collider's evaluated ``matrix_world`` and, where something can deform it, its
evaluated mesh), for an 8k- and a 100k-vertex grid over 250 frames, in ms per frame (medians of
``--repeats`` runs, each in a fresh file): a keyframed object (only its matrix is read per
frame), the same bent by a keyframed two-bone armature (its mesh is read every frame: ``to_mesh``
+ ``foreach_get``), and, for comparison, ``frame_set`` alone on the armature scene (what Blender
pays for playing it) and what reading the armature scene's mesh through ``to_mesh`` +
``vertices.foreach_get('co')`` would cost instead of the ``position`` attribute
(:func:`blender_addon.convert.evaluated_positions`). "to the core's Animation" is the
conversion of the rows into the core's float64 world-space rows (a body with goals or pins;
without them only two rows are kept). Numbers only: nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r'''
import json, sys, time
sys.path.insert(0, ROOT)
import numpy as np
t0 = time.perf_counter()
import bpy
import blender_addon
blender_addon.register()
from opd_core.meshio import load_mesh
mesh_in = load_mesh(ROOT + "/tests/data/bunny.ply")
for o in list(bpy.data.objects):
    bpy.data.objects.remove(o)
scene = bpy.context.scene
scene.frame_start, scene.frame_end = 1, FRAMES
scene.render.fps = 24

def bunny(name):
    me = bpy.data.meshes.new(name)
    me.from_pydata(mesh_in.vertices.tolist(), [], mesh_in.faces.tolist())
    me.update()
    ob = bpy.data.objects.new(name, me)
    scene.collection.objects.link(ob)
    ob.rotation_euler = (1.5707963, 0.0, 0.0)  # the file is y-up
    ob.location = (0.0, 0.0, 0.0)
    bpy.context.view_layer.update()
    zmin = min((ob.matrix_world @ v.co).z for v in me.vertices)
    ob.location.z = 0.3 - zmin  # lowest point 0.3 m above the ground
    bpy.context.view_layer.update()
    return ob

def height(ob, frame):
    scene.frame_set(frame)
    ev = ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
    m = ev.to_mesh()
    zs = np.array([(ob.matrix_world @ v.co).z for v in m.vertices])
    ev.to_mesh_clear()
    return float(zs.max() - zs.min()), float(zs.min())

out = {"vertices": len(mesh_in.vertices)}
ob = bunny("Bunny")
ob.opd.role = "SOFT_BODY"
ob.select_set(True)
bpy.context.view_layer.objects.active = ob
scene.opd.use_ground = True
scene.opd.ground_height = 0.0
h0 = height(ob, 1)
t = time.perf_counter()
status = bpy.ops.opd.bake(objects="Bunny")
out["opd_bake_s"] = time.perf_counter() - t
out["opd_status"] = sorted(status)
out["opd_particles"] = ob.opd.particle_count
out["opd_height_start"], _ = h0
out["opd_height_end"], out["opd_min_z_end"] = height(ob, FRAMES)
out["opd_report"] = ob.opd.last_report
if SOFTBODY:
    bpy.ops.mesh.primitive_plane_add(size=20.0, location=(0, 0, 0))
    plane = bpy.context.object
    plane.modifiers.new("Collision", "COLLISION")
    sb_ob = bunny("BunnySB")
    ob.hide_viewport = True
    sb = sb_ob.modifiers.new("Softbody", "SOFT_BODY")
    sb_ob.soft_body.use_goal = False  # the default goal pins every vertex in place: nothing would fall
    sb.point_cache.frame_start, sb.point_cache.frame_end = 1, FRAMES
    sb_h0 = height(sb_ob, 1)
    t = time.perf_counter()
    for f in range(1, FRAMES + 1):
        scene.frame_set(f)
        sb_ob.evaluated_get(bpy.context.evaluated_depsgraph_get())
    out["softbody_s"] = time.perf_counter() - t
    out["softbody_height_start"] = sb_h0[0]
    out["softbody_height_end"], out["softbody_min_z_end"] = height(sb_ob, FRAMES)
print("BENCH " + json.dumps(out), flush=True)
'''


READING = r'''
import json, statistics, sys, time
sys.path.insert(0, ROOT)
import numpy as np
import bpy
import blender_addon
blender_addon.register()
from blender_addon import evaluated, convert

def scene_with(side, armature):
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, FRAMES
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=side - 1, y_subdivisions=side - 1, size=1.0)
    grid = bpy.context.object
    grid.opd.role = "SOFT_BODY"
    if armature:
        arm = bpy.data.objects.new("Rig", bpy.data.armatures.new("Rig"))
        scene.collection.objects.link(arm)
        bpy.context.view_layer.objects.active = arm
        bpy.ops.object.mode_set(mode="EDIT")
        a = arm.data.edit_bones.new("a"); a.head, a.tail = (-0.5, 0, 0), (0, 0, 0)
        b = arm.data.edit_bones.new("b"); b.head, b.tail, b.parent, b.use_connect = (0, 0, 0), (0.5, 0, 0), a, True
        bpy.ops.object.mode_set(mode="OBJECT")
        n = len(grid.data.vertices)
        x = np.empty(3 * n, np.float32); grid.data.vertices.foreach_get("co", x); x = x.reshape(n, 3)[:, 0]
        grid.vertex_groups.new(name="a").add([int(i) for i in np.flatnonzero(x < 0)], 1.0, "REPLACE")
        grid.vertex_groups.new(name="b").add([int(i) for i in np.flatnonzero(x >= 0)], 1.0, "REPLACE")
        grid.modifiers.new("Armature", "ARMATURE").object = arm
        pose = arm.pose.bones["b"]
        pose.rotation_mode = "XYZ"
        for f, angle in ((1, 0.0), (FRAMES // 2, 1.0), (FRAMES, 0.0)):
            pose.rotation_euler = (angle, 0.0, 0.0); pose.keyframe_insert("rotation_euler", frame=f)
    for f, z in ((1, 0.0), (FRAMES, 1.0)):
        grid.location.z = z; grid.keyframe_insert("location", index=2, frame=f)
    return scene, grid

def frame_set_only(scene, grid):
    t = time.perf_counter()
    for f in evaluated.read_order(1, FRAMES):
        scene.frame_set(f)
    return time.perf_counter() - t

def to_mesh_only(scene, grid):
    dg = bpy.context.evaluated_depsgraph_get()
    spent = 0.0
    for f in evaluated.read_order(1, FRAMES):
        scene.frame_set(f)
        t = time.perf_counter()
        ev = grid.evaluated_get(dg)
        me = ev.to_mesh()
        co = convert.get_positions(me.vertices, len(me.vertices))
        ev.to_mesh_clear()
        spent += time.perf_counter() - t
    return spent

def read(scene, grid):
    t = time.perf_counter()
    reading = evaluated.read_objects(scene, [grid])[grid.name]
    return time.perf_counter() - t, reading

out = {}
frames = len(evaluated.read_order(1, FRAMES))
scene, grid = scene_with(10, True)  # warm-up: the first read in a process imports the core
read(scene, grid)[1].animation()
for side in SIDES:
    for armature in (False, True):
        key = f"{side * side}_{'armature' if armature else 'keyframed'}"
        runs = {"read": [], "animation": [], "frame_set": [], "to_mesh": []}
        for _ in range(REPEATS):
            scene, grid = scene_with(side, armature)
            seconds, reading = read(scene, grid)
            runs["read"].append(seconds)
            t = time.perf_counter(); reading.animation(); runs["animation"].append(time.perf_counter() - t)
            if armature:
                runs["frame_set"].append(frame_set_only(scene, grid))
                runs["to_mesh"].append(to_mesh_only(scene, grid))
            kind = reading.kind
            del reading
        out[key] = {"vertices": side * side, "frames": frames, "kind": kind,
                    **{f"{k}_ms_per_frame": 1000.0 * statistics.median(v) / frames for k, v in runs.items() if v}}
print("BENCH " + json.dumps(out), flush=True)
'''


def reading(frames: int, repeats: int) -> dict:
    code = f"ROOT = {str(ROOT)!r}\nFRAMES = {frames}\nREPEATS = {repeats}\nSIDES = (90, 317)\n" + READING
    proc = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, PYTHONUNBUFFERED="1"),
                          capture_output=True, text=True, timeout=3600)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("BENCH ")]
    if proc.returncode != 0 or not lines:
        raise SystemExit(f"benchmark child failed ({proc.returncode}):\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}")
    return json.loads(lines[-1][6:])


def run(frames: int, cache: str, softbody: bool) -> dict:
    code = f"ROOT = {str(ROOT)!r}\nFRAMES = {frames}\nSOFTBODY = {softbody}\n" + CHILD
    env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONUNBUFFERED="1")
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=3600)
    wall = time.perf_counter() - t
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("BENCH ")]
    if proc.returncode != 0 or not lines:
        raise SystemExit(f"benchmark child failed ({proc.returncode}):\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}")
    result = json.loads(lines[-1][6:])
    result["process_s"] = wall
    first = [ln for ln in proc.stdout.splitlines() if "first frame done after" in ln]
    if first:
        result["first_frame_s"] = float(first[-1].split("after ")[1].split(" s")[0])
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=None, help="100 (the bake), 250 (--reading)")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--reading", action="store_true", help="the cost of reading an animated scene")
    parser.add_argument("--repeats", type=int, default=3, help="runs per case of --reading (medians)")
    args = parser.parse_args()
    if args.reading:
        result = reading(args.frames or 250, args.repeats)
        print(f"reading an animated scene over {args.frames or 250} frames (+ the one before), bpy 5.0.1, "
              f"ms per frame, medians of {args.repeats} runs:")
        for key, r in result.items():
            extra = (f"; frame_set alone {r['frame_set_ms_per_frame']:.2f}, to_mesh + foreach_get "
                     f"{r['to_mesh_ms_per_frame']:.2f}" if "frame_set_ms_per_frame" in r else "")
            print(f"  {r['vertices']:>6} vertices, {key.split('_')[1]:<9} ({r['kind']}): read {r['read_ms_per_frame']:.2f}, "
                  f"to the core's Animation {r['animation_ms_per_frame']:.2f}{extra}")
        if args.json:
            args.json.write_text(json.dumps(result, indent=2))
        return 0
    args.frames = args.frames or 100
    cache = tempfile.mkdtemp(prefix="opd_bench_numba_")
    cold = run(args.frames, cache, softbody=False)
    warm = run(args.frames, cache, softbody=True)
    report = {"frames": args.frames, "cold": cold, "warm": warm}
    print(f"bunny: {warm['vertices']} vertices, {warm['opd_particles']} particles, {args.frames} frames (bpy 5.0.1)")
    print(f"OPD bake, cold numba cache: {cold['opd_bake_s']:.1f} s (first frame after {cold.get('first_frame_s', float('nan')):.1f} s)")
    print(f"OPD bake, warm numba cache: {warm['opd_bake_s']:.1f} s (first frame after {warm.get('first_frame_s', float('nan')):.1f} s)")
    print(f"Blender Soft Body, same mesh: {warm['softbody_s']:.1f} s")
    print(f"height start -> end: OPD {warm['opd_height_start']:.3f} -> {warm['opd_height_end']:.3f} m; "
          f"Soft Body {warm['softbody_height_start']:.3f} -> {warm['softbody_height_end']:.3f} m")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
