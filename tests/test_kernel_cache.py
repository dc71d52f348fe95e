"""opd_core.kernel_cache: numba's cache keyed by the content of the whole core and its version.

The behaviour across processes is checked on a miniature core (the real ``jit.py`` and
``kernel_cache.py`` copied into a package ``minicore`` with two tiny kernels in two modules),
so each child process compiles in about a second; that the real extension's shipped cache
loads in Blender is checked by ``tests/test_cold_start_bpy.py``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from opd_core import kernel_cache

ROOT = Path(__file__).resolve().parents[1]
CORE = ROOT / "opd_core"

CONSTS = """from .jit import kernel

SCALE = {scale}


@kernel
def scale(x):
    return x * SCALE
"""
USE = """from ..consts import scale
from ..jit import kernel


@kernel
def twice_scaled(x):
    return 2.0 * scale(x)
"""
CHILD = """import json
from minicore import kernel_cache
from minicore.sub import use
value = use.twice_scaled(1.0)
print("RESULT " + json.dumps({"value": value, "key": kernel_cache.key(), **kernel_cache.compile_counts()}))
"""


def make_minicore(parent: Path, scale: float = 2.0, version: str = "9.9.9") -> Path:
    pkg = parent / "minicore"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text(f'__version__ = "{version}"\n')
    shutil.copyfile(CORE / "jit.py", pkg / "jit.py")
    shutil.copyfile(CORE / "kernel_cache.py", pkg / "kernel_cache.py")
    (pkg / "consts.py").write_text(CONSTS.format(scale=scale))
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "use.py").write_text(USE)
    return pkg


def run_child(parent: Path, cache: Path, **env_extra: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES", "NUMBA_DISABLE_JIT")}
    env.update(PYTHONPATH=str(parent), NUMBA_CACHE_DIR=str(cache), **env_extra)
    proc = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True, timeout=300, cwd=parent)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, proc.stdout + proc.stderr
    return json.loads(lines[-1][len("RESULT "):])


# ---------------------------------------------------------------- the key
def test_key_follows_every_source_file_and_the_version_not_file_times(tmp_path):
    pkg = make_minicore(tmp_path)
    key = kernel_cache.source_key(pkg, "9.9.9")
    assert key.startswith("9.9.9-") and len(key) == len("9.9.9-") + 16
    future = time.time() + 3600
    for path in pkg.rglob("*.py"):
        os.utime(path, (future, future))
    (pkg / "__pycache__").mkdir()
    (pkg / "__pycache__" / "x.cpython-311.pyc").write_bytes(b"junk")
    (pkg / "notes.txt").write_text("not code")
    (pkg / kernel_cache.SHIPPED_DIR_NAME / key).mkdir(parents=True)
    (pkg / kernel_cache.SHIPPED_DIR_NAME / key / "stray.py").write_text("x = 1\n")
    assert kernel_cache.source_key(pkg, "9.9.9") == key  # times, caches and non-sources do not count
    assert kernel_cache.source_key(pkg, "9.9.10") != key  # the version does
    (pkg / "sub" / "use.py").write_text(USE + "\n# a comment\n")
    edited = kernel_cache.source_key(pkg, "9.9.9")
    assert edited != key  # any edit of any module does
    (pkg / "sub" / "new.py").write_text("")
    assert kernel_cache.source_key(pkg, "9.9.9") not in (key, edited)  # and a new module


def test_the_real_core_key_is_the_one_in_use():
    assert kernel_cache.key() == kernel_cache.source_key(CORE)
    from opd_core import __version__

    assert kernel_cache.key().startswith(__version__ + "-")


# ---------------------------------------------------------------- folders
def test_prune_keeps_the_key_in_use_and_the_most_recent_others_only(tmp_path):
    now = time.time()
    names = [f"0.1.{i}-{i:016x}" for i in range(6)]
    for age, name in enumerate(names):
        folder = tmp_path / name
        folder.mkdir()
        (folder / ".last-used").touch()
        os.utime(folder / ".last-used", (now - 100 * age, now - 100 * age))
    foreign = [tmp_path / "solver_0123456789abcdef0123456789abcdef01234567", tmp_path / "mine"]
    for f in foreign:
        f.mkdir()
    removed = kernel_cache.prune(tmp_path, names[5], keep_others=2)
    assert sorted(p.name for p in removed) == sorted(names[2:5])
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == sorted([names[0], names[1], names[5], *(f.name for f in foreign)])


def test_prepare_seeds_a_shipped_cache_once_without_overwriting(tmp_path):
    shipped = tmp_path / "shipped"
    (shipped / "pkg.sub").mkdir(parents=True)
    (shipped / "pkg.sub" / "k-1.py311.nbi").write_bytes(b"shipped index")
    (shipped / "pkg.sub" / "k-1.py311.1.nbc").write_bytes(b"shipped data")
    base = tmp_path / "base"
    (base / "1.0-" / "x").mkdir(parents=True)  # not a key: left alone
    folder = base / "1.0-00000000000000aa"
    (folder / "pkg.sub").mkdir(parents=True)
    (folder / "pkg.sub" / "k-1.py311.nbi").write_bytes(b"compiled here")
    got = kernel_cache.prepare_key_dir(base, folder.name, shipped)
    assert got == folder
    assert (folder / "pkg.sub" / "k-1.py311.nbi").read_bytes() == b"compiled here"
    assert (folder / "pkg.sub" / "k-1.py311.1.nbc").read_bytes() == b"shipped data"
    assert (folder / ".seeded").exists() and (folder / ".last-used").exists()
    (folder / "pkg.sub" / "k-1.py311.1.nbc").unlink()
    kernel_cache.prepare_key_dir(base, folder.name, shipped)
    assert not (folder / "pkg.sub" / "k-1.py311.1.nbc").exists()  # seeded once only
    assert not list(folder.rglob("*.tmp"))


# ---------------------------------------------------------------- across processes
def test_an_edit_in_a_called_module_recompiles_its_callers(tmp_path):
    """numba's own cache=True would load ``twice_scaled`` compiled with the old ``scale`` inlined:
    its stamp is ``use.py``'s, which did not change."""
    pkg = make_minicore(tmp_path)
    cache = tmp_path / "cache"
    first = run_child(tmp_path, cache)
    assert first["value"] == 4.0 and first["compiled"] >= 1
    again = run_child(tmp_path, cache)
    assert again["value"] == 4.0 and again["compiled"] == 0 and again["loaded"] >= 1 and again["key"] == first["key"]
    (pkg / "consts.py").write_text(CONSTS.format(scale=3.0))
    edited = run_child(tmp_path, cache)
    assert edited["key"] != first["key"]
    assert edited["value"] == 6.0 and edited["compiled"] >= 1, edited
    keys = sorted(p.name for p in (cache / "opd").iterdir())
    assert keys == sorted([first["key"], edited["key"]])  # the old key is kept (most recent others)


def test_a_portable_cache_shipped_with_the_core_loads_elsewhere_with_new_file_times(tmp_path):
    """What build.py ships: compiled with NUMBA_CPU_NAME=generic, copied in a core installed in
    another folder with other file times, loaded on this machine's CPU without compiling."""
    build_parent = tmp_path / "build"
    make_minicore(build_parent)
    built = run_child(build_parent, tmp_path / "build-cache", NUMBA_CPU_NAME="generic")
    assert built["compiled"] >= 1
    install_parent = tmp_path / "install"
    installed = make_minicore(install_parent)
    shutil.copytree(tmp_path / "build-cache" / "opd" / built["key"],
                    installed / kernel_cache.SHIPPED_DIR_NAME / built["key"],
                    ignore=shutil.ignore_patterns(".last-used", ".seeded"))
    future = time.time() + 7200
    for path in installed.rglob("*"):
        os.utime(path, (future, future))
    user_cache = tmp_path / "user-cache"
    got = run_child(install_parent, user_cache)
    assert got["key"] == built["key"]
    assert got["value"] == 4.0 and got["compiled"] == 0 and got["loaded"] >= 1, got
    assert (user_cache / "opd" / got["key"] / ".seeded").exists()


def test_kernels_run_without_the_jit(tmp_path):
    make_minicore(tmp_path)
    got = run_child(tmp_path, tmp_path / "cache", NUMBA_DISABLE_JIT="1")
    assert got["value"] == 4.0 and got["compiled"] == 0 and got["loaded"] == 0


def test_an_unwritable_base_falls_back_to_the_temporary_folder(tmp_path):
    make_minicore(tmp_path)
    base = tmp_path / "not-a-folder"
    base.write_text("a file where the cache folder should be")
    (tmp_path / "tmp").mkdir()
    got = run_child(tmp_path, base, TMPDIR=str(tmp_path / "tmp"))
    assert got["value"] == 4.0
    assert (tmp_path / "tmp" / "opd-numba-cache" / got["key"]).is_dir()
