"""Bake OPD soft bodies headless, from a shell or a render farm.

    blender -b scene.blend --python <addon folder>/opd_bake.py -- \\
        --objects Suzanne --frames 1-48 --output pc2 --save

Options (after ``--``):

--objects A,B       objects to bake (default: every OPD soft body in the scene); an object whose
                    OPD role is None becomes a soft body
--frames S-E        frame range (default: the scene's)
--output MODE       ``shape_keys`` or ``pc2`` (default: the scene's OPD output setting)
--substeps N, --iterations N   override the scene's solver settings
--save              save the .blend afterwards (required for ``pc2``: the cache path is relative)

Exits 0 on success; on any error prints ``OPD error: ...`` on stderr and exits 1 (2 for bad
arguments), whatever Blender itself would do with an uncaught exception.
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
from typing import Any


def _fail(message: str, code: int = 1) -> None:
    sys.stdout.flush()
    sys.stderr.write(f"OPD error: {message}\n")
    sys.stderr.flush()
    # Blender turns SystemExit inside --python into its own exit; os._exit makes the code stick.
    os._exit(code)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        _fail(f"opd_bake.py: {message}", 2)


def _args(argv: list[str]) -> argparse.Namespace:
    parser = _Parser(prog="blender -b FILE.blend --python opd_bake.py --", description="Bake OPD soft bodies headless.")
    parser.add_argument("--objects", action="append", default=[], help="object names, comma separated")
    parser.add_argument("--frames", default=None, help="frame range START-END")
    parser.add_argument("--output", choices=("shape_keys", "pc2", "point_cache"), default=None)
    parser.add_argument("--substeps", type=int, default=None)
    parser.add_argument("--iterations", type=int, default=None)
    parser.add_argument("--save", action="store_true", help="save the .blend after baking")
    return parser.parse_args(argv)


HERE = os.path.dirname(os.path.abspath(__file__))


def _loaded_package() -> str | None:
    """Name of the already imported package whose folder is this script's folder."""
    for name, mod in list(sys.modules.items()):
        path = getattr(mod, "__file__", None)
        if path and os.path.basename(path) == "__init__.py" and os.path.dirname(os.path.abspath(path)) == HERE:
            return name
    return None


def _ensure_addon() -> str:
    """Enable the OPD add-on this script belongs to if needed; returns its package name."""
    import bpy

    name = _loaded_package()
    if name is not None and hasattr(bpy.types.Object, "opd"):
        return name
    import addon_utils

    modules: Any = addon_utils.modules(refresh=True)  # type: ignore[func-returns-value]
    for mod in modules:
        if os.path.dirname(os.path.abspath(getattr(mod, "__file__", "") or "")) == HERE:
            addon_utils.enable(mod.__name__, default_set=True)
            if hasattr(bpy.types.Object, "opd"):
                return mod.__name__
    # not installed: load this folder directly as a package (development checkout)
    import importlib

    parent, name = os.path.split(HERE)
    if parent not in sys.path:
        sys.path.insert(0, parent)
    importlib.import_module(name).register()
    return name


def main(argv: list[str]) -> int:
    args = _args(argv)
    import bpy

    from importlib import import_module

    package = _ensure_addon()
    env: Any = import_module(f"{package}.env")
    try:
        env.ensure_dependencies()  # convert needs numpy
    except env.MissingDependencyError as exc:  # numba or numpy missing for this Blender
        _fail(str(exc))
    convert: Any = import_module(f"{package}.convert")
    scene: Any = bpy.context.scene
    if args.frames is not None:
        try:
            start, end = convert.parse_frames(args.frames)
        except ValueError as exc:
            _fail(str(exc), 2)
        scene.frame_start, scene.frame_end = start, end
    if args.output is not None:
        scene.opd.output = "SHAPE_KEYS" if args.output == "shape_keys" else "POINT_CACHE"
    if args.substeps is not None:
        scene.opd.substeps = args.substeps
    if args.iterations is not None:
        scene.opd.iterations = args.iterations
    names = convert.parse_names(args.objects)
    for name in names:
        obj: Any = bpy.data.objects.get(name)
        if obj is None:
            _fail(f"{name}: no object of that name in {bpy.data.filepath or 'this file'}; "
                  f"objects are {', '.join(o.name for o in bpy.data.objects)}")
        if obj.opd.role == "NONE":
            obj.opd.role = "SOFT_BODY"
    if scene.opd.output == "POINT_CACHE" and not bpy.data.filepath:
        _fail("--output pc2 writes //opd_cache/ next to the .blend; open a saved .blend")
    print(f"OPD: baking {', '.join(names) or 'all soft bodies'} frames {scene.frame_start}-{scene.frame_end} "
          f"to {scene.opd.output.lower()}", flush=True)
    ops: Any = bpy.ops
    try:
        if names:
            result = ops.opd.bake(objects=",".join(names))
        else:
            result = ops.opd.bake(all=True)
    except RuntimeError as exc:  # operator reports of type ERROR surface as RuntimeError
        _fail(str(exc).replace("Error: ", "").strip())
    if result != {"FINISHED"}:
        _fail("the bake did not finish (see the messages above)")
    if args.save:
        bpy.ops.wm.save_mainfile()
        print(f"OPD: saved {bpy.data.filepath}", flush=True)
    return 0


if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    try:
        code = main(argv)
    except SystemExit:
        raise
    except BaseException:  # noqa: BLE001 - any failure must give a non-zero exit
        traceback.print_exc()
        _fail("unexpected failure (traceback above); please report it")
    sys.stdout.flush()
    sys.stderr.flush()
    if code:
        os._exit(code)
