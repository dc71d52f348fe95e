#!/usr/bin/env python3
"""Cold start of a fresh install: clicking Bake on the bunny until its first baked frame.

    python bench/bench_cold_start.py [--zip dist/opd-<version>-linux_x64.zip] [--frames 3]
                                     [--runs 2] [--json out.json]

Builds the extension zip for this platform (``build.py --offline`` from ``.cache/wheels``) unless
``--zip`` names one, then runs child processes with the ``bpy`` module (5.0.1), each in a fresh
Blender user folder (so a fresh extension install and an empty per-user numba cache; the file times
of the installed sources are the install's):

1. **cold**: install the zip, enable it, build the README demo's scene (the bunny, 1,500 particles
   by default, dropped on the ground), ``bpy.ops.opd.bake``; the first baked frame's time is taken
   from the bake's own progress line ("frame 1/N"), counted from the call of the operator;
2. **warm** (same user folder, a new process): the same bake again, its particles regenerated
   (the first bake's are stored on the object of an unsaved file, which this run does not have).

Every stdout line of the child is stamped with the time since the operator was called, so the
phases (generating, weights, compiling, frames) show where the wait goes. With ``--runs 2`` the
cold and warm pair runs twice. Numbers only: nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def child(zip_path: str, frames: int) -> int:
    """In a fresh process with ``bpy``: install (if needed), build the scene, bake, report."""
    stamps: list[tuple[float, str]] = []
    t_call = [0.0]
    real_stdout = sys.stdout

    class Stamped:
        def write(self, text: str) -> int:
            for line in text.splitlines():
                if line.strip():
                    stamps.append((time.perf_counter() - t_call[0], line))
            return real_stdout.write(text)

        def flush(self) -> None:
            real_stdout.flush()

    t0 = time.perf_counter()
    import bpy

    bpy.ops.wm.read_userpref()
    installed = hasattr(bpy.ops.opd, "bake") and hasattr(bpy.types.Object, "opd")
    t_install = time.perf_counter()
    if not installed:
        bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
    install_s = time.perf_counter() - t_install
    sys.path.insert(0, str(ROOT / "scripts"))
    import demo_blender

    ob = demo_blender.bunny_scene(bpy, str(ROOT / "tests" / "data" / "bunny.ply"), frames)
    sys.stdout = Stamped()  # type: ignore[assignment]
    t_call[0] = time.perf_counter()
    bpy.ops.opd.bake(objects=ob.name)
    total = time.perf_counter() - t_call[0]
    sys.stdout = real_stdout
    first = next((t for t, line in stamps if "frame 1/" in line), None)
    kernel_cache = next(m for name, m in sys.modules.items() if name.endswith("opd_core.kernel_cache"))
    counts = kernel_cache.compile_counts()
    result = {"first_frame_s": first, "bake_s": total, "install_s": install_s, "installed_before": installed,
              "startup_s": t_call[0] - t0, "particles": int(ob.opd.particle_count) if hasattr(ob.opd, "particle_count")
              else None, "kernels_loaded": counts["loaded"], "kernels_compiled": counts["compiled"],
              "log": [f"{t:7.2f} s  {line}" for t, line in stamps]}
    print("OPD-BENCH " + json.dumps(result), flush=True)
    return 0


def run_child(zip_path: Path, home: Path, frames: int) -> dict:
    env = dict(os.environ)
    env.pop("NUMBA_CACHE_DIR", None)  # the extension picks its per-user folder, fresh in a fresh home
    env["BLENDER_USER_RESOURCES"] = str(home)
    env["PYTHONUNBUFFERED"] = "1"
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, __file__, "--child", str(zip_path), "--frames", str(frames)],
                          env=env, capture_output=True, text=True, timeout=1800)
    wall = time.perf_counter() - t
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("OPD-BENCH ")]
    if proc.returncode != 0 or not lines:
        raise SystemExit(f"child failed ({proc.returncode}):\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}")
    out = json.loads(lines[-1][len("OPD-BENCH "):])
    out["process_s"] = wall
    return out


def build_zip(out: Path) -> Path:
    subprocess.run([sys.executable, str(ROOT / "build.py"), "--offline", "--wheels-dir", str(ROOT / ".cache" / "wheels"),
                    "--out", str(out), "--legacy-python"], check=True)
    return next(p for p in out.glob("*.zip") if not p.name.endswith("-legacy.zip"))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--zip", type=Path, default=None, help="extension zip (default: build one)")
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--runs", type=int, default=1)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        return child(args.child, args.frames)
    with tempfile.TemporaryDirectory(prefix="opd-cold-") as tmp:
        zip_path = args.zip.resolve() if args.zip else build_zip(Path(tmp) / "dist")
        results = []
        for r in range(args.runs):
            home = Path(tmp) / f"home{r}"
            for kind in ("cold", "warm"):
                res = run_child(zip_path, home, args.frames)
                res["kind"] = kind
                results.append(res)
                print(f"{kind}: first frame {res['first_frame_s']:.1f} s after Bake "
                      f"(bake {res['bake_s']:.1f} s, install {res['install_s']:.1f} s, "
                      f"process {res['process_s']:.1f} s; kernels: {res['kernels_loaded']} loaded, "
                      f"{res['kernels_compiled']} compiled)", flush=True)
                for line in res["log"]:
                    if "frame 2/" in line:
                        break
                    print("   ", line)
    if args.json:
        args.json.write_text(json.dumps({"zip": str(zip_path), "frames": args.frames, "runs": results}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
