"""Open a baked .blend and dump what OPD left in it: modifiers, cache path, evaluated positions.

    blender -b BAKED.blend --python b34_verify.py -- OUT.npz FRAME [FRAME ...]
"""

from __future__ import annotations

import importlib
import json
import sys

import bpy

args = sys.argv[sys.argv.index("--") + 1:]
out, frames = args[0], [int(a) for a in args[1:]]
importlib.import_module("opd.env").ensure_dependencies()
import numpy as np  # noqa: E402

obj = bpy.data.objects["Suzanne"]
mods = [(m.name, m.type) for m in obj.modifiers]
for m in obj.modifiers:
    if m.type != "MESH_CACHE":
        m.show_viewport = False  # compare the cache itself, before the user's modifiers
positions = []
for f in frames:
    bpy.context.scene.frame_set(f)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    me = ev.to_mesh()
    flat = np.empty(len(me.vertices) * 3, dtype=np.float32)
    me.vertices.foreach_get("co", flat)
    positions.append(flat.reshape(-1, 3))
    ev.to_mesh_clear()
keys = {}
fcurves = []
if obj.data.shape_keys is not None:
    for kb in obj.data.shape_keys.key_blocks:
        if kb.name.startswith("OPD."):
            flat = np.empty(len(kb.data) * 3, dtype=np.float32)
            kb.data.foreach_get("co", flat)
            keys[kb.name] = flat.reshape(-1, 3)
    ad = obj.data.shape_keys.animation_data
    if ad is not None and ad.action is not None:
        fcurves = [fc.data_path for fc in ad.action.fcurves]  # the pre-4.4 API
np.savez(out, positions=np.stack(positions), frames=np.array(frames),
         key_names=np.array(sorted(keys)), key_data=np.stack([keys[k] for k in sorted(keys)]) if keys else np.zeros(0))
print("OPD-RESULT " + json.dumps({
    "modifiers": mods,
    "cache_file": obj.opd.cache_file,
    "cache_abspath": bpy.path.abspath(obj.opd.cache_file) if obj.opd.cache_file else "",
    "shape_keys": [kb.name for kb in obj.data.shape_keys.key_blocks] if obj.data.shape_keys else [],
    "fcurves": fcurves,
}), flush=True)
