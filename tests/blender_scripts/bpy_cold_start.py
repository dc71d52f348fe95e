"""In the ``bpy`` module: install the extension zip into a fresh user folder, push the installed
files' times into the future, bake the README demo's bunny (2 frames) and report how the kernels
came: ``OPD-RESULT {"compiled": ..., "loaded": ..., ...}``.

    python bpy_cold_start.py EXTENSION.zip
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

zip_path = sys.argv[1]
import bpy  # noqa: E402

bpy.ops.wm.read_userpref()
bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
addon = next(name for name in sys.modules if name.endswith(".opd") and name.startswith("bl_ext."))
addon_dir = Path(sys.modules[addon].__file__).parent
future = time.time() + 86400
for path in (addon_dir / "opd_core").rglob("*"):
    os.utime(path, (future, future))
sys.path.insert(0, str(ROOT / "scripts"))
import demo_blender  # noqa: E402

ob = demo_blender.bunny_scene(bpy, str(ROOT / "tests" / "data" / "bunny.ply"), 2)
t = time.perf_counter()
bpy.ops.opd.bake(objects=ob.name)
bake_s = time.perf_counter() - t
env = sys.modules[f"{addon}.env"]
kc = sys.modules[f"{addon}.opd_core.kernel_cache"]
key_dir = kc.key_dir()
print("OPD-RESULT " + json.dumps({
    **kc.compile_counts(),
    "addon": addon,
    "key": kc.key(),
    "key_dir": str(key_dir),
    "seeded": (key_dir / ".seeded").exists(),
    "shipped": sorted(p.name for p in (addon_dir / "opd_core" / kc.SHIPPED_DIR_NAME).iterdir()),
    "numba_cache_dir": os.environ.get("NUMBA_CACHE_DIR", ""),
    "solver_cache_warm": env.solver_cache_warm(),
    "shape_keys": len(ob.data.shape_keys.key_blocks) if ob.data.shape_keys else 0,
    "bake_s": bake_s,
}), flush=True)
