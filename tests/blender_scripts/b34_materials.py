"""Issue 18's add-on checks (presets, plasticity, force fields, fracture) in Blender 3.4's legacy
add-on: the same checks as in bpy 5.0 (tests/test_addon_bpy.py), one process.

    blender -b --python b34_materials.py -- WORKDIR [NAME ...]
"""

from __future__ import annotations

import importlib
import json
import os
import sys
from typing import Any

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import bpy  # noqa: E402
import check_runner  # noqa: E402  (beside this script)

PACKAGE = "opd"
SCRIPTS = ("bpy_presets_checks", "bpy_plasticity_checks", "bpy_forces_checks", "bpy_fracture_checks")


def main() -> None:
    args = sys.argv[sys.argv.index("--") + 1:]
    work, only = args[0], args[1:] or None
    check_runner.enable(PACKAGE)
    results: dict[str, Any] = {"checks": {}, "timings": {}, "version": list(bpy.app.version)}
    record = check_runner.recorder(results)

    for script in SCRIPTS:
        module = importlib.import_module(script)
        module.run(record, results, PACKAGE, os.path.join(work, script), only)
    print("OPD-RESULT " + json.dumps(results), flush=True)


main()
