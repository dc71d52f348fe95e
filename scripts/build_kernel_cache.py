#!/usr/bin/env python3
"""numba's cache of every kernel OPD's default scenes use, compiled for a portable CPU, to ship.

    python scripts/build_kernel_cache.py CORE_DIR PACKAGE OUT [--work DIR]

``CORE_DIR`` is the ``opd_core`` folder exactly as a zip ships it; ``PACKAGE`` the import name the
core has where it is installed (``bl_ext.user_default.opd.opd_core`` for the extension installed
from disk: numba's cache files name the modules they import, see :mod:`opd_core.kernel_cache`).
Writes ``OUT/<key>/`` (the core's cache key: version and content hash) and prints
``OPD-KERNEL-CACHE <json>`` with the key, the file count and size, and both runs' counts.
``build.py`` calls this for the extension of the platform it runs on.

1. **fill**: a child process imports the core under ``PACKAGE`` and runs the workloads (generate
   and bake 2 frames of each ``examples/*.toml`` scene, the add-on's default bunny, and variants
   for the stages and options those leave out: self-collision off, pins, dual-quaternion
   skinning, no ground) with ``NUMBA_CPU_NAME=generic`` and no extra CPU features: code any CPU
   of this architecture runs. ``--work`` keeps that cache between builds (an unchanged core
   compiles nothing; any edit changes the key and compiles everything again).
2. **check**: a second child on a copy of the result, with this machine's own CPU, runs the same
   workloads and must load every kernel and compile none: the portable kernels are found although
   the CPU differs, the file times are new, and the folder is another one.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
DATA = ROOT / "tests" / "data"
FRAMES = 2


def workloads(package: str, out: Path) -> None:
    """Generate and bake the scenes whose kernels a fresh install should not wait for."""
    import dataclasses
    import importlib

    import numpy as np

    scene_mod = importlib.import_module(f"{package}.scene")
    bake = importlib.import_module(f"{package}.bake").bake
    settings = importlib.import_module(f"{package}.solver.settings")
    meshio = importlib.import_module(f"{package}.meshio")
    BodySpec = scene_mod.BodySpec

    scenes = {p.stem: scene_mod.Scene.load(p) for p in sorted(EXAMPLES.glob("*.toml"))}
    drop = scenes["bunny_drop"]
    body = drop.bodies[0]
    # the add-on's defaults: generator and material as a new soft body gets them (1,500 candidates)
    default_body = dataclasses.replace(body, generator=None, material=None)
    scenes["addon_default"] = dataclasses.replace(drop, bodies=(default_body,))
    soft_off = dataclasses.replace(body, material=dataclasses.replace(body.material, self_collision=False))
    scenes["self_collision_off"] = dataclasses.replace(drop, bodies=(soft_off,))
    pinned = dataclasses.replace(body, pin_vertices=np.arange(0, body.vertices.shape[0], 97))
    scenes["pinned_no_ground"] = dataclasses.replace(drop, bodies=(pinned,), ground=None)
    scenes["dqs"] = drop.with_overrides(skinning="dqs")
    suzanne = meshio.load_mesh(DATA / "suzanne.ply")  # the add-on tests' mesh, as a rigid body
    lifted = np.diag([0.2, 0.2, 0.2, 1.0])
    lifted[2, 3] = 0.3
    rigid = BodySpec(name="suzanne", vertices=suzanne.vertices, faces=suzanne.faces, matrix_world=lifted,
                     material=settings.Material(stiffness=1.0))
    scenes["rigid_suzanne"] = dataclasses.replace(drop, bodies=(rigid,))
    for name, scene in scenes.items():
        t = time.perf_counter()
        bake(scene.with_overrides(frames=FRAMES), out / name)
        print(f"  {name}: {time.perf_counter() - t:.1f} s", flush=True)


def _child(package: str, out: Path) -> int:
    t = time.perf_counter()
    workloads(package, out)
    import importlib

    kernel_cache = importlib.import_module(f"{package}.kernel_cache")
    counts = kernel_cache.compile_counts()
    counts["key"] = kernel_cache.key()
    counts["seconds"] = time.perf_counter() - t
    print("OPD-COUNTS " + json.dumps(counts), flush=True)
    return 0


def _package_tree(root: Path, package: str, core_dir: Path) -> None:
    """``root/<package as folders>/`` holding a copy of ``core_dir``, each parent an empty package."""
    parts = package.split(".")
    folder = root
    for part in parts[:-1]:
        folder = folder / part
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "__init__.py").touch()
    shutil.copytree(core_dir, folder / parts[-1], ignore=shutil.ignore_patterns("__pycache__", "_kernel_cache"))


def _run(package: str, tree: Path, cache_dir: Path, out: Path, portable: bool) -> dict:
    env = {k: v for k, v in os.environ.items()
           if k not in ("NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES", "NUMBA_DISABLE_JIT", "OPD_CHECK_KERNEL_TYPES")}
    env["NUMBA_CACHE_DIR"] = str(cache_dir)
    env["PYTHONPATH"] = str(tree)
    if portable:
        env["NUMBA_CPU_NAME"] = "generic"  # numba then defaults NUMBA_CPU_FEATURES to "" (none)
    proc = subprocess.run([sys.executable, __file__, "--child", package, str(out)], env=env, cwd=tree,
                          capture_output=True, text=True)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("OPD-COUNTS ")]
    if proc.returncode != 0 or not lines:
        raise SystemExit(f"error: the kernel-cache workloads failed ({proc.returncode}):\n"
                         f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return json.loads(lines[-1][len("OPD-COUNTS "):])


def build(core_dir: Path, package: str, out: Path, work: Path | None = None) -> dict:
    """Fill and check the cache (see the module docstring); returns what was built."""
    with tempfile.TemporaryDirectory(prefix="opd-kernel-cache-") as tmp:
        tree = Path(tmp) / "tree"
        _package_tree(tree, package, core_dir)
        cache_dir = work if work is not None else Path(tmp) / "cache"
        fill = _run(package, tree, cache_dir, Path(tmp) / "out-fill", portable=True)
        keyed = fill["key"]
        source = cache_dir / "opd" / keyed
        check_dir = Path(tmp) / "check"
        shutil.copytree(source, check_dir / "opd" / keyed, ignore=shutil.ignore_patterns(".last-used", ".seeded", "*.tmp"))
        check = _run(package, tree, check_dir, Path(tmp) / "out-check", portable=False)
        if check["compiled"]:
            raise SystemExit(f"error: the shipped kernel cache misses kernels a fresh install would compile: "
                             f"{check['compiled_names']}")
        dest = out / keyed
        shutil.rmtree(dest, ignore_errors=True)
        shutil.copytree(source, dest, ignore=shutil.ignore_patterns(".last-used", ".seeded", "*.tmp"))
    files = [p for p in dest.rglob("*") if p.is_file()]
    return {"key": keyed, "package": package, "files": len(files), "bytes": sum(p.stat().st_size for p in files),
            "fill": fill, "check": check}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("core_dir", type=Path, nargs="?")
    parser.add_argument("package", nargs="?")
    parser.add_argument("out", type=Path, nargs="?")
    parser.add_argument("--work", type=Path, default=None, help="keep the compile cache here between builds")
    parser.add_argument("--child", nargs=2, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        return _child(args.child[0], Path(args.child[1]))
    if not (args.core_dir and args.package and args.out):
        parser.error("give CORE_DIR PACKAGE OUT")
    result = build(args.core_dir.resolve(), args.package, args.out.resolve(),
                   args.work.resolve() if args.work else None)
    print("OPD-KERNEL-CACHE " + json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
