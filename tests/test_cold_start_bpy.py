"""The linux-x64 extension ships numba's cache of its kernels: a fresh install's first bake loads
every kernel and compiles none (issue 19's cold start). Runs the real ``bpy`` 5.0.1 module in a
child process with a fresh Blender user folder; the installed files get new times first."""

from __future__ import annotations

import sys
import zipfile

import pytest

from blender_scripts import harness

pytestmark = [pytest.mark.blender, pytest.mark.slow]


def test_fresh_install_loads_the_shipped_kernels_and_compiles_none(tmp_path):
    sys.path.insert(0, str(harness.ROOT))
    import build

    assert build.this_platform() == "linux-x64", "the shipped cache is built for linux-x64 (this machine's)"
    zips = harness.built_zips()
    with zipfile.ZipFile(zips["extension"]) as zf:
        shipped = {n.split("/")[2] for n in zf.namelist() if n.startswith("opd_core/_kernel_cache/")}
    assert len(shipped) == 1, shipped
    home = tmp_path / "home"
    proc = harness.run([sys.executable, str(harness.SCRIPTS / "bpy_cold_start.py"), str(zips["extension"])],
                       harness.child_env(home), timeout=600)
    got = harness.result_of(proc, "a fresh install's first bake in bpy")
    assert got["addon"] == "bl_ext.user_default.opd"
    assert got["shipped"] == sorted(shipped) == [got["key"]]
    assert got["key_dir"].startswith(str(home)) and got["seeded"], got
    assert got["compiled"] == 0, f"compiled on a fresh install: {got['compiled_names']}"
    assert got["loaded"] >= 20 and got["solver_cache_warm"], got
    assert got["shape_keys"] >= 2
