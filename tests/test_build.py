"""build.py: extension and legacy zips with the right wheels and nothing else."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

from blender_scripts import harness

ROOT = harness.ROOT


@pytest.fixture(scope="module")
def zips():
    return harness.built_zips()


def test_extension_zip_layout_and_manifest(zips):
    with zipfile.ZipFile(zips["extension"]) as zf:
        names = zf.namelist()
        manifest = tomllib.loads(zf.read("blender_manifest.toml").decode())
    assert "__init__.py" in names and "opd_bake.py" in names and "opd_core/__init__.py" in names
    assert "opd_core/bake.py" in names and "opd_core/solver/__init__.py" in names or "opd_core/solver/model.py" in names
    assert manifest["id"] == "opd" and manifest["blender_version_min"] == "4.2.0"
    assert manifest["license"] == ["SPDX:GPL-3.0-or-later"]
    assert "permissions" not in manifest or "network" not in manifest["permissions"]
    assert manifest["platforms"] == [harness_platform()]
    wheels = manifest["wheels"]
    dists = sorted(Path(w).name.split("-")[0] for w in wheels)
    assert "numba" in dists and "llvmlite" in dists and "numpy" not in dists, dists
    for w in wheels:
        assert w.startswith("./wheels/") and w[2:] in names, w
        assert "cp311" in w
    leftovers = [n for n in names if re.search(r"(__pycache__|\.pyc$|(^|/)tests?/|\.tmp$|(^|/)\.)", n)]
    assert not leftovers, leftovers
    assert not any(n.startswith("wheels/") and n not in [w[2:] for w in wheels] for n in names)


def test_zips_ship_the_product_only(zips):
    """The developer tools (tools/: the gallery) and the seed's examples stay out of both zips."""
    for kind in ("extension", "legacy"):
        with zipfile.ZipFile(zips[kind]) as zf:
            names = zf.namelist()
        extra = [n for n in names if re.search(r"(^|/)(tools|examples|gallery)(/|\.py$)", n)]
        assert not extra, (kind, extra)


def harness_platform() -> str:
    sys.path.insert(0, str(ROOT))
    import build

    return build.this_platform()


def test_legacy_zip_is_one_addon_folder_with_bl_info_and_numpy(zips):
    with zipfile.ZipFile(zips["legacy"]) as zf:
        names = zf.namelist()
        init = zf.read("opd/__init__.py").decode()
    assert {n.split("/")[0] for n in names} == {"opd"}
    assert "bl_info" in init and '"blender": (3, 4, 0)' in init
    assert "opd/blender_manifest.toml" not in names
    wheels = [n for n in names if n.startswith("opd/wheels/")]
    assert {Path(w).name.split("-")[0] for w in wheels} >= {"numba", "llvmlite", "numpy"}


def test_wheels_are_hash_verified(zips):
    sums = (harness.WHEELS / "SHA256SUMS").read_text()
    with zipfile.ZipFile(zips["extension"]) as zf:
        for name in zf.namelist():
            if name.endswith(".whl"):
                assert Path(name).name in sums, name


def _fake_wheel(folder: Path, name: str, requires: list[str]) -> None:
    dist, ver = name.split("-")[:2]
    with zipfile.ZipFile(folder / name, "w") as zf:
        meta = f"Metadata-Version: 2.1\nName: {dist}\nVersion: {ver}\n" + "".join(f"Requires-Dist: {r}\n" for r in requires)
        zf.writestr(f"{dist}-{ver}.dist-info/METADATA", meta)
        zf.writestr(f"{dist}/__init__.py", "")


def test_split_platforms_offline_from_a_local_wheel_folder(tmp_path):
    wheels = tmp_path / "wheels"
    wheels.mkdir()
    for plat in ("win_amd64", "macosx_12_0_arm64"):
        for py in ("311", "310"):
            _fake_wheel(wheels, f"numba-0.68.1-cp{py}-cp{py}-{plat}.whl", ["llvmlite<0.51,>=0.50.0dev0", "numpy<2.4,>=1.24"])
            _fake_wheel(wheels, f"llvmlite-0.50.0-cp{py}-cp{py}-{plat}.whl", [])
            _fake_wheel(wheels, f"scipy-1.17.1-cp{py}-cp{py}-{plat}.whl", [])
            _fake_wheel(wheels, f"numpy-1.26.4-cp{py}-cp{py}-{plat}.whl", [])
    out = tmp_path / "dist"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "build.py"), "--platform", "windows-x64", "macos-arm64", "--offline",
         "--wheels-dir", str(wheels), "--out", str(out), "--numba", "numba==0.68.1", "--legacy-python", "3.11"],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    built = sorted(p.name for p in out.glob("*.zip"))
    assert built == ["opd-0.1.0-macos_arm64-legacy.zip", "opd-0.1.0-macos_arm64.zip",
                     "opd-0.1.0-windows_x64-legacy.zip", "opd-0.1.0-windows_x64.zip"], built
    with zipfile.ZipFile(out / "opd-0.1.0-windows_x64.zip") as zf:
        manifest = tomllib.loads(zf.read("blender_manifest.toml").decode())
    assert manifest["platforms"] == ["windows-x64"]
    assert all("win_amd64" in w and "cp311" in w for w in manifest["wheels"]), manifest["wheels"]
    with zipfile.ZipFile(out / "opd-0.1.0-macos_arm64-legacy.zip") as zf:
        legacy = [n for n in zf.namelist() if n.endswith(".whl")]
    assert legacy and all("macosx" in n and "cp311" in n for n in legacy), legacy


def test_offline_without_wheels_fails_with_the_fix(tmp_path):
    proc = subprocess.run(
        [sys.executable, str(ROOT / "build.py"), "--platform", "windows-x64", "--offline",
         "--wheels-dir", str(tmp_path), "--out", str(tmp_path / "dist"), "--numba", "numba==0.68.1"],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode != 0 and "--offline" in (proc.stderr + proc.stdout)


def test_extension_ships_the_kernel_cache_of_its_own_sources(zips, tmp_path):
    """The linux-x64 extension carries numba's cache of its kernels (scripts/build_kernel_cache.py),
    under the key of exactly the sources it ships; the legacy zip carries none."""
    from opd_core import kernel_cache

    with zipfile.ZipFile(zips["extension"]) as zf:
        names = zf.namelist()
        zf.extractall(tmp_path / "ext", [n for n in names if n.startswith("opd_core/")])
    cached = [n for n in names if n.startswith("opd_core/_kernel_cache/")]
    keys = {n.split("/")[2] for n in cached}
    version = re.search(r'__version__\s*=\s*"([^"]+)"', (tmp_path / "ext" / "opd_core" / "__init__.py").read_text()).group(1)
    assert keys == {kernel_cache.source_key(tmp_path / "ext" / "opd_core", version)}, keys
    assert keys == {kernel_cache.key()}  # the zip's sources are this checkout's
    packages = {n.split("/")[3] for n in cached}
    assert packages >= {"bl_ext.user_default.opd.opd_core.solver", "bl_ext.user_default.opd.opd_core.generator",
                        "bl_ext.user_default.opd.opd_core"}, packages
    assert any(n.endswith(".nbi") for n in cached) and any(n.endswith(".nbc") for n in cached)
    with zipfile.ZipFile(zips["legacy"]) as zf:
        assert not [n for n in zf.namelist() if "_kernel_cache" in n]


def test_no_kernel_cache_option_and_other_platforms_ship_none(zips, tmp_path):  # zips: the wheels are there
    sys.path.insert(0, str(ROOT))
    import build

    wheels = [build.Wheel(Path("numba-0.68.1-cp311-cp311-win_amd64.whl"))]
    assert "platform" in build.kernel_cache_unavailable("windows-x64", wheels)
    assert build.kernel_cache_unavailable(build.this_platform(), [build.Wheel(Path(
        "numba-0.1.0-cp311-cp311-manylinux_2_28_x86_64.whl"))]).startswith("numba 0.1.0 is shipped")
    proc = subprocess.run(
        [sys.executable, str(ROOT / "build.py"), "--offline", "--wheels-dir", str(harness.WHEELS),
         "--out", str(tmp_path), "--legacy-python", "--no-kernel-cache"],
        capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    ext = next(tmp_path.glob("*.zip"))
    with zipfile.ZipFile(ext) as zf:
        assert not [n for n in zf.namelist() if "_kernel_cache" in n]
