"""Issue 18's add-on checks (presets, plasticity, force fields, fracture) in Blender 3.4's legacy
add-on: the same checks as in bpy 5.0 (tests/test_addon_bpy.py), one process.

    blender -b --python b34_materials.py -- WORKDIR [NAME ...]
"""

from __future__ import annotations

import importlib
import json
import os
import sys
import traceback
from typing import Any, Callable

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import bpy  # noqa: E402

PACKAGE = "opd"
SCRIPTS = ("bpy_presets_checks", "bpy_plasticity_checks", "bpy_forces_checks", "bpy_fracture_checks")


def main() -> None:
    args = sys.argv[sys.argv.index("--") + 1:]
    work, only = args[0], args[1:] or None
    if not hasattr(bpy.types.Object, "opd"):
        import addon_utils

        addon_utils.enable(PACKAGE, default_set=True)
    results: dict[str, Any] = {"checks": {}, "timings": {}, "version": list(bpy.app.version)}

    def record(name: str) -> Callable[[Callable[[], Any]], None]:
        def go(fn: Callable[[], Any]) -> None:
            try:
                detail = fn()
                results["checks"][name] = {"ok": True, "detail": "" if detail is None else str(detail)}
            except Exception:  # noqa: BLE001 - recorded, the other checks still run
                results["checks"][name] = {"ok": False, "detail": traceback.format_exc()}
            print(f"{'ok  ' if results['checks'][name]['ok'] else 'FAIL'} {name}: "
                  f"{results['checks'][name]['detail']}", flush=True)
        return go

    for script in SCRIPTS:
        module = importlib.import_module(script)
        module.run(record, results, PACKAGE, os.path.join(work, script), only)
    print("OPD-RESULT " + json.dumps(results), flush=True)


main()
