"""Pytest-side helpers for the add-on tests: build the zips once, run Blender in subprocesses.

Blender (the ``bpy`` module or the ``blender`` binary) always runs in a child process so a crash
fails one test instead of killing pytest. Child scripts print one line ``OPD-RESULT <json>``;
:func:`run_script` returns that JSON.

Install folders are fixed under ``.cache/`` and reinstalled only when the zip changes, so numba's
cache of the installed ``opd_core`` stays warm between runs (a fresh install has fresh file times,
which invalidates numba's cache).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = Path(__file__).resolve().parent
CACHE = ROOT / ".cache"
DIST = CACHE / "test-dist"
WHEELS = CACHE / "wheels"
DATA = ROOT / "tests" / "data"


def _inputs_digest() -> str:
    h = hashlib.sha256()
    for base in (ROOT / "blender_addon", ROOT / "opd_core"):
        for path in sorted(base.rglob("*")):
            if path.is_file() and "__pycache__" not in path.parts and path.suffix in (".py", ".toml"):
                h.update(str(path.relative_to(ROOT)).encode())
                h.update(path.read_bytes())
    h.update((ROOT / "build.py").read_bytes())
    return h.hexdigest()[:16]


def built_zips() -> dict[str, Path]:
    """{"extension": zip, "legacy": zip} for this platform, rebuilt when the sources changed."""
    digest = _inputs_digest()
    stamp = DIST / "STAMP"
    if not (stamp.exists() and stamp.read_text() == digest):
        shutil.rmtree(DIST, ignore_errors=True)
        DIST.mkdir(parents=True)
        proc = subprocess.run(
            [sys.executable, str(ROOT / "build.py"), "--out", str(DIST), "--wheels-dir", str(WHEELS),
             "--legacy-python", "3.11"],
            capture_output=True, text=True, timeout=900,
        )
        if proc.returncode != 0:
            raise AssertionError(f"build.py failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
        stamp.write_text(digest)
    zips = sorted(DIST.glob("*.zip"))
    legacy = [z for z in zips if z.name.endswith("-legacy.zip")]
    ext = [z for z in zips if not z.name.endswith("-legacy.zip")]
    assert len(ext) == 1 and len(legacy) == 1, f"expected one extension and one legacy zip in {DIST}: {zips}"
    return {"extension": ext[0], "legacy": legacy[0]}


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def child_env(home: Path, **extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env.pop("NUMBA_CACHE_DIR", None)  # the add-on must pick its own per-user folder
    env["BLENDER_USER_RESOURCES"] = str(home)  # Blender 4.2+: config, scripts, extensions
    env["BLENDER_USER_CONFIG"] = str(home / "config")  # Blender 3.x
    env["BLENDER_USER_SCRIPTS"] = str(home / "scripts")
    env["BLENDER_USER_DATAFILES"] = str(home / "datafiles")
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra)
    return env


def run(cmd: list[str], env: dict[str, str], timeout: float, cwd: Path | None = None) -> subprocess.CompletedProcess:
    try:
        return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout, cwd=cwd)
    except subprocess.TimeoutExpired as exc:
        raise AssertionError(
            f"timed out after {timeout} s: {' '.join(cmd)}\n--- stdout\n{exc.stdout}\n--- stderr\n{exc.stderr}"
        ) from None


def result_of(proc: subprocess.CompletedProcess, what: str) -> dict:
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("OPD-RESULT ")]
    if proc.returncode != 0 or not lines:
        raise AssertionError(
            f"{what} failed with exit code {proc.returncode}\n--- stdout (tail)\n{proc.stdout[-6000:]}"
            f"\n--- stderr (tail)\n{proc.stderr[-6000:]}"
        )
    return json.loads(lines[-1][len("OPD-RESULT "):])


def addon_module(name: str):
    """A Blender-free module of the add-on, from a stand-in package ``opd_addon`` whose
    ``__init__`` (which imports ``bpy``) never runs."""
    import importlib
    import types

    if "opd_addon" not in sys.modules:
        package = types.ModuleType("opd_addon")
        package.__path__ = [str(ROOT / "blender_addon")]
        sys.modules["opd_addon"] = package
    return importlib.import_module(f"opd_addon.{name}")


def blender_34() -> str:
    exe = shutil.which("blender")
    if exe is None:
        raise AssertionError("Debian's blender is not installed; run: bash scripts/setup.sh --blender")
    return exe
