"""Make a .blend with Suzanne (from an .npz of the core loader's arrays) set up as an OPD soft body.

    blender -b --python b34_scene.py -- SUZANNE.npz OUT.blend
"""

from __future__ import annotations

import json
import sys

import bpy

npz_path, out = sys.argv[sys.argv.index("--") + 1:][:2]
# numpy is not part of Debian's Blender: the add-on's first use unpacks its own
import importlib

importlib.import_module("opd.env").ensure_dependencies()
import numpy as np  # noqa: E402

for leftover in list(bpy.data.objects):
    bpy.data.objects.remove(leftover)
data = np.load(npz_path)
mesh = bpy.data.meshes.new("Suzanne")
mesh.from_pydata(data["vertices"].tolist(), [], data["faces"].tolist())
mesh.update()
obj = bpy.data.objects.new("Suzanne", mesh)
bpy.context.scene.collection.objects.link(obj)
obj.location = (0.0, 0.0, 1.2)
obj.rotation_euler = (0.3, 0.0, 0.2)
obj.opd.role = "SOFT_BODY"
obj.select_set(True)
bpy.context.view_layer.objects.active = obj
obj.modifiers.new("UserBevel", "BEVEL")
scene = bpy.context.scene
scene.frame_start, scene.frame_end = 1, 48
bpy.ops.wm.save_as_mainfile(filepath=out)
print("OPD-RESULT " + json.dumps({"vertices": len(mesh.vertices)}), flush=True)
