"""Running a bpy check script on its own: record each check's outcome, and the script's main.

A check script (``bpy_*_checks.py``) offers ``run(record, results, package, work, only)``; inside
tests/test_addon_bpy.py, ``bpy_addon_checks.py`` calls it with its own ``check``. Alone, or in
Blender 3.4 (tests/test_addon_blender34.py), :func:`main` runs it:

    python bpy_X_checks.py WORKDIR [NAME ...]                         # this checkout's add-on
    blender -b --python bpy_X_checks.py -- WORKDIR --package opd [NAME ...]   # an installed one
"""

from __future__ import annotations

import importlib
import json
import os
import sys
import traceback
from typing import Any, Callable


def recorder(results: dict[str, Any]) -> Callable[[str], Callable[[Callable[[], Any]], None]]:
    """``record(name)(fn)``: run check ``fn``, keep ``{"ok", "detail"}`` (the traceback when it
    raised) in ``results["checks"][name]`` and print it; the other checks still run."""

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

    return record


def enable(package: str) -> None:
    """This checkout's add-on (``blender_addon``, registered from the source) or an installed
    one (enabled through ``addon_utils``)."""
    import bpy

    if package == "blender_addon":
        sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
        importlib.import_module(package).register()
    elif not hasattr(bpy.types.Object, "opd"):
        import addon_utils

        addon_utils.enable(package, default_set=True)


def main(run: Callable[..., None]) -> None:
    """Parse ``WORKDIR [--package P] [NAME ...]`` (after ``--`` under Blender), enable the
    add-on, run the checks and print ``OPD-RESULT {json}`` (what tests/blender_scripts/harness
    reads)."""
    import bpy

    args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
    work, rest = args[0], args[1:]
    package = "blender_addon"
    if "--package" in rest:
        k = rest.index("--package")
        package = rest[k + 1]
        del rest[k:k + 2]
    enable(package)
    results: dict[str, Any] = {"checks": {}, "timings": {}, "version": list(bpy.app.version)}
    run(recorder(results), results, package, work, rest or None)
    print("OPD-RESULT " + json.dumps(results), flush=True)
