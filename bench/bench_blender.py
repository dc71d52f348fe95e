#!/usr/bin/env python3
"""End-to-end benchmark inside Blender: the bunny dropped on a ground, 100 frames.

    python bench/bench_blender.py [--frames 100] [--json out.json]

Runs two child processes with the ``bpy`` module (5.0.1), both using the add-on from this
checkout and the same fresh numba cache folder:

1. **cold**: empty numba cache: the first bake pays the JIT compile;
2. **warm**: the same cache: what every later Blender session pays.

In each, OPD's bake is timed from calling ``bpy.ops.opd.bake`` to the shape keys being written,
and (in the warm run) Blender's built-in Soft Body is timed on the same mesh over the same frames,
with a collision plane as its ground, in the same process. The bunny's height before and after
shows whether a body kept its shape. Numbers only: nothing is asserted.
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
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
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
