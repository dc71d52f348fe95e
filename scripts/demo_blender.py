"""The README's demo inside the ``bpy`` module: install the built extension, drop a mesh on a ground,
bake, save ``demo.blend`` and a PNG strip of a few baked frames.

    python scripts/demo_blender.py dist/opd-<version>-<platform>.zip OUT_DIR \
        [--mesh tests/data/bunny.ply] [--frames 48]

Uses an isolated Blender user folder under OUT_DIR (so the user's own Blender is untouched) and
renders with Workbench (works headless, no GPU); falls back to Cycles on the CPU at 4 samples.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _extent(mesh_path: str):
    sys.path.insert(0, str(ROOT))
    from opd_core.meshio import load_mesh

    vertices = load_mesh(mesh_path).vertices
    return vertices.max(0) - vertices.min(0)


def bunny_scene(bpy, mesh_path: str, frames: int):
    """The demo's scene in the current ``bpy`` file: ``mesh_path`` as a soft body (stiffness 0.8)
    resting half its size above OPD's ground, frames 1 to ``frames``; returns the object. Also
    what ``bench/bench_cold_start.py`` bakes."""
    sys.path.insert(0, str(ROOT))
    from opd_core.meshio import load_mesh

    mesh_in = load_mesh(mesh_path)
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, frames
    me = bpy.data.meshes.new("Body")
    me.from_pydata(mesh_in.vertices.tolist(), [], mesh_in.faces.tolist())
    me.update()
    for poly in me.polygons:
        poly.use_smooth = True
    ob = bpy.data.objects.new(Path(mesh_path).stem, me)
    scene.collection.objects.link(ob)
    ext = mesh_in.vertices.max(0) - mesh_in.vertices.min(0)
    if Path(mesh_path).stem == "bunny":
        ob.rotation_euler = (1.5707963, 0.0, 0.4)  # the bunny file is y-up
    bpy.context.view_layer.update()
    zmin = min((ob.matrix_world @ v.co).z for v in me.vertices)
    ob.location.z = 0.5 * float(ext.max()) - zmin
    ob.opd.role = "SOFT_BODY"
    ob.opd.stiffness = 0.8
    scene.opd.use_ground = True
    return ob


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("zip")
    parser.add_argument("out", type=Path)
    parser.add_argument("--mesh", default=str(ROOT / "tests" / "data" / "bunny.ply"))
    parser.add_argument("--frames", type=int, default=48)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("BLENDER_USER_RESOURCES", str((args.out / "blender-user").resolve()))

    import bpy
    import numpy as np

    bpy.ops.wm.read_userpref()
    if not hasattr(bpy.ops.opd, "bake") or not hasattr(bpy.types.Object, "opd"):
        bpy.ops.extensions.package_install_files(filepath=str(Path(args.zip).resolve()), repo="user_default",
                                                 enable_on_install=True)
    ob = bunny_scene(bpy, args.mesh, args.frames)
    scene = bpy.context.scene
    ext = _extent(args.mesh)
    t = time.perf_counter()
    bpy.ops.opd.bake(objects=ob.name)
    print(f"demo: baked {args.frames} frames in {time.perf_counter() - t:.1f} s", flush=True)

    bpy.ops.mesh.primitive_plane_add(size=20.0 * float(ext.max()), location=(0.0, 0.0, 0.0))
    centre = np.array(ob.location)
    size = float(ext.max())
    cam_data = bpy.data.cameras.new("Camera")
    cam = bpy.data.objects.new("Camera", cam_data)
    scene.collection.objects.link(cam)
    cam.location = (centre[0] + 0.0, centre[1] - 4.0 * size, 1.2 * size)
    direction = np.array([centre[0], centre[1], 0.35 * size]) - np.array(cam.location)
    import mathutils

    cam.rotation_euler = mathutils.Vector(direction).to_track_quat("-Z", "Y").to_euler()
    scene.camera = cam
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    scene.collection.objects.link(sun)
    sun.rotation_euler = (0.6, 0.2, 0.5)
    scene.render.resolution_x, scene.render.resolution_y = 320, 240
    scene.render.image_settings.file_format = "PNG"
    blend = args.out / "demo.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend.resolve()))

    picks = sorted({1, args.frames // 4, args.frames // 2, (3 * args.frames) // 4, args.frames})
    frames_png = []
    for engine in ("BLENDER_WORKBENCH", "CYCLES"):
        try:
            scene.render.engine = engine
            if engine == "CYCLES":
                scene.cycles.device = "CPU"
                scene.cycles.samples = 4
            for f in picks:
                scene.frame_set(f)
                path = args.out / f"frame_{f:04d}.png"
                scene.render.filepath = str(path.resolve())
                bpy.ops.render.render(write_still=True)
                frames_png.append(path)
            break
        except RuntimeError as exc:  # no headless Workbench on this machine: try Cycles
            print(f"demo: {engine} failed ({exc}); trying the next engine", flush=True)
            frames_png = []
    strip = bpy.data.images.new("strip", width=320 * len(frames_png), height=240)
    pixels = np.zeros((240, 320 * len(frames_png), 4), dtype=np.float32)
    for i, path in enumerate(frames_png):
        img = bpy.data.images.load(str(path.resolve()))
        pixels[:, i * 320:(i + 1) * 320] = np.array(img.pixels[:], dtype=np.float32).reshape(240, 320, 4)
    strip.pixels.foreach_set(pixels.ravel())
    strip.filepath_raw = str((args.out / "demo_strip.png").resolve())
    strip.file_format = "PNG"
    strip.save()
    print(f"demo: wrote {blend} and {args.out / 'demo_strip.png'} (frames {picks})", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
