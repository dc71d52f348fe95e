"""Install and enable the legacy OPD add-on zip in this Blender (3.x) and save the preferences.

    blender -b --factory-startup --python b34_install.py -- LEGACY.zip
"""

from __future__ import annotations

import json
import os
import sys

import addon_utils
import bpy

zip_path = sys.argv[sys.argv.index("--") + 1]
bpy.ops.preferences.addon_install(filepath=zip_path, overwrite=True)
addon_utils.modules_refresh()
bpy.ops.preferences.addon_enable(module="opd")
bpy.ops.wm.save_userpref()
mod = sys.modules.get("opd")
ok = hasattr(bpy.types.Object, "opd") and hasattr(bpy.ops.opd, "bake")
print("OPD-RESULT " + json.dumps({
    "ok": bool(ok),
    "addon_dir": os.path.dirname(mod.__file__) if mod else "",
    "version": list(bpy.app.version),
}), flush=True)
