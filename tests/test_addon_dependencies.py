"""blender_addon/env.py: every module the core needs is checked, with its version, and whatever is
missing, too old or broken comes from the bundled wheels (issue 19: numba on Blender's path but no
scipy failed with "No module named 'scipy'").

The fallbacks run in child processes started with ``python -S`` and a ``PYTHONPATH`` that holds
exactly what a user's Blender would see (links to this Python's numpy and numba, fake old
modules, fake bundled wheels); the last test does it in Debian's Blender 3.4.1 with the real
legacy zip and the real wheels.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

from blender_scripts import harness

ROOT = harness.ROOT
env = harness.addon_module("env")


# ---------------------------------------------------------------- versions
@pytest.mark.parametrize("text, expected", [
    ("1.26.4", (1, 26, 4)), ("2.0.0rc1", (2, 0, 0)), ("0.50.0dev0", (0, 50, 0)), ("1.10", (1, 10)),
    ("0.68.1+3.g1a2b", (0, 68, 1)), ("", ()),
])
def test_version_tuple(text, expected):
    assert env.version_tuple(text) == expected


@pytest.mark.parametrize("version, spec, ok", [
    ("1.26.4", ">=1.24,<2.4", True), ("2.4.0", ">=1.24,<2.4", False), ("1.23.5", ">=1.24", False),
    ("1.24", ">=1.24.0", True), ("0.50.0dev0", ">=0.50.0dev0,<0.51", True), ("1.10.1", "!=1.10.1", False),
    ("3.0", "", True), ("1.26.4", "==1.26.4", True),
])
def test_satisfies(version, spec, ok):
    assert env.satisfies(version, spec) is ok


def test_minimums_are_pyprojects():
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    minimums = {re.split(r"[<>=!~]", d)[0]: re.search(r">=([\w.]+)", d).group(1) for d in deps if ">=" in d}
    for r in env.REQUIREMENTS:
        assert minimums[r.module] == r.minimum, (r, minimums)
    # every module the core imports at module level outside the report (which the add-on imports
    # only for the quality report, and which needs nothing more) is a requirement or the stdlib
    imported = set()
    for path in (ROOT / "opd_core").rglob("*.py"):
        imported |= set(re.findall(r"^\s*(?:from|import)\s+(numpy|numba|scipy|llvmlite|trimesh)\b", path.read_text(), re.M))
    assert imported - {"trimesh"} <= {r.module for r in env.REQUIREMENTS}, imported  # trimesh: only meshio's files


def test_wheel_requires_reads_the_metadata(tmp_path):
    wheel = _fake_wheel(tmp_path, "numba", "0.68.1", requires=["llvmlite<0.51,>=0.50.0dev0", "numpy<2.4,>=1.24"])
    assert env.wheel_requires(wheel, "numpy") == "<2.4,>=1.24"
    assert env.wheel_requires(wheel, "llvmlite") == "<0.51,>=0.50.0dev0"
    assert env.wheel_requires(wheel, "scipy") is None


def test_the_old_cache_layout_goes_from_the_addons_own_folder_only(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setitem(sys.modules, "bpy", None)  # no Blender: the user cache folder
    monkeypatch.setitem(sys.modules, "numba.core.config", None)  # keep this process's numba cache as it is
    own = tmp_path / "opd" / "numba_cache"
    old = own / f"solver_{'ab' * 20}"
    keep = [own / "opd" / "0.1.0-0123456789abcdef", own / "notes"]
    for folder in (old, *keep):
        folder.mkdir(parents=True)
    assert env.configure_numba_cache() == own
    assert not old.exists() and all(k.exists() for k in keep)
    theirs = tmp_path / "theirs"
    (theirs / f"solver_{'ab' * 20}").mkdir(parents=True)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(theirs))
    env.configure_numba_cache()
    assert (theirs / f"solver_{'ab' * 20}").exists()  # a folder the user chose is left alone


# ---------------------------------------------------------------- fallbacks, in child processes
def _fake_wheel(folder: Path, dist: str, version: str, requires: list[str] = ()) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    tag = f"cp{sys.version_info.major}{sys.version_info.minor}"
    wheel = folder / f"{dist}-{version}-{tag}-{tag}-manylinux_2_28_x86_64.whl"
    with zipfile.ZipFile(wheel, "w") as zf:
        zf.writestr(f"{dist}/__init__.py", f'__version__ = "{version}"\nBUNDLED = True\n')
        zf.writestr(f"{dist}-{version}.dist-info/METADATA",
                    f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n"
                    + "".join(f"Requires-Dist: {r}\n" for r in requires))
    return wheel


def _fake_installed(folder: Path, dist: str, version: str) -> Path:
    """An installed ``dist`` of ``version`` in ``folder`` (a package and its dist-info)."""
    (folder / dist).mkdir(parents=True, exist_ok=True)
    (folder / dist / "__init__.py").write_text(f'__version__ = "{version}"\n')
    info = folder / f"{dist}-{version}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n")
    return folder


def _real(folder: Path, *dists: str) -> Path:
    """Links to this Python's own installation of ``dists`` (packages, dist-info, .libs)."""
    folder.mkdir(parents=True, exist_ok=True)
    for dist in dists:
        module = __import__(dist)
        site = Path(module.__file__).resolve().parents[1]
        for entry in site.iterdir():
            if entry.name == dist or entry.name.startswith((f"{dist}-", f"{dist}.libs")):
                (folder / entry.name).symlink_to(entry)
    return folder


CHILD = r"""
import json, os, sys, types, importlib
from pathlib import Path
cfg = json.loads(os.environ["OPD_TEST_CFG"])
package = types.ModuleType("opd_addon")
package.__path__ = [cfg["addon"]]
sys.modules["opd_addon"] = package
env = importlib.import_module("opd_addon.env")
env.WHEELS_DIR = Path(cfg["wheels"])
out = {}
try:
    env.ensure_dependencies()
    out["ok"] = True
    for name in ("numpy", "numba", "scipy", "llvmlite"):
        if name in sys.modules or name in cfg.get("import", []):
            m = importlib.import_module(name)
            out[name] = [m.__version__, m.__file__, bool(getattr(m, "BUNDLED", False))]
except env.MissingDependencyError as exc:
    out["ok"] = False
    out["error"] = str(exc)
print("RESULT " + json.dumps(out))
"""


def _run(tmp_path: Path, path: list[Path], wheels: Path, imports: tuple[str, ...] = ("scipy",)) -> dict:
    child_env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    child_env.update(
        PYTHONPATH=os.pathsep.join(str(p) for p in path), XDG_CACHE_HOME=str(tmp_path / "xdg"),
        NUMBA_CACHE_DIR=str(tmp_path / "numba"), HOME=str(tmp_path / "home"),
        OPD_TEST_CFG=json.dumps({"addon": str(ROOT / "blender_addon"), "wheels": str(wheels), "import": list(imports)}))
    proc = subprocess.run([sys.executable, "-S", "-c", CHILD], env=child_env, capture_output=True, text=True,
                          timeout=300)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, proc.stdout + proc.stderr
    return json.loads(lines[-1][len("RESULT "):])


@pytest.fixture(scope="module")
def user_site(tmp_path_factory):
    """numpy and numba (with llvmlite) as a user's PYTHONPATH would hold them: no scipy."""
    return _real(tmp_path_factory.mktemp("user-site"), "numpy", "numba", "llvmlite")


def test_numba_without_scipy_gets_the_bundled_scipy_only(tmp_path, user_site):
    wheels = tmp_path / "wheels"
    _fake_wheel(wheels, "scipy", "9.9.9", requires=["numpy<3,>=1.20"])
    _fake_wheel(wheels, "numba", "9.9.9")
    got = _run(tmp_path, [user_site], wheels, imports=("scipy", "numba"))
    assert got["ok"], got
    assert got["scipy"][0] == "9.9.9" and got["scipy"][2], got  # bundled
    assert str(tmp_path / "xdg") in got["scipy"][1]
    assert got["numba"][1].startswith(str(user_site)) and not got["numba"][2]  # the user's numba stays
    unpacked = sorted(p.name for p in (tmp_path / "xdg" / "opd").glob("deps-*/*"))
    assert unpacked == [f"scipy-9.9.9-{_tag()}-{_tag()}-manylinux_2_28_x86_64"], unpacked


def test_a_too_old_scipy_is_replaced_by_the_bundled_one(tmp_path, user_site):
    old = _fake_installed(tmp_path / "old", "scipy", "1.2.0")
    wheels = tmp_path / "wheels"
    _fake_wheel(wheels, "scipy", "9.9.9")
    got = _run(tmp_path, [old, user_site], wheels)
    assert got["ok"] and got["scipy"][0] == "9.9.9" and got["scipy"][2], got


@pytest.mark.parametrize("have_old", [False, True])
def test_without_a_bundled_wheel_the_error_names_module_versions_and_fix(tmp_path, user_site, have_old):
    path = [_fake_installed(tmp_path / "old", "scipy", "1.2.0")] if have_old else []
    got = _run(tmp_path, [*path, user_site], tmp_path / "no-wheels")
    assert not got["ok"]
    message = got["error"]
    assert "scipy >= 1.10" in message and "pip install --target" in message and "PYTHONPATH" in message, message
    if have_old:
        assert "found scipy 1.2.0" in message and "older than 1.10" in message, message
    else:
        assert "found no scipy" in message, message


def test_a_bundled_wheel_that_does_not_fit_this_numpy_is_not_used(tmp_path, user_site):
    wheels = tmp_path / "wheels"
    _fake_wheel(wheels, "scipy", "9.9.9", requires=["numpy>=9"])
    got = _run(tmp_path, [user_site], wheels)
    import numpy

    assert not got["ok"] and "needs numpy >=9" in got["error"] and numpy.__version__ in got["error"], got


def test_a_too_old_numpy_is_reported_not_replaced(tmp_path, user_site):
    old = _fake_installed(tmp_path / "old", "numpy", "1.20.0")
    wheels = tmp_path / "wheels"
    _fake_wheel(wheels, "numpy", "1.26.4")
    got = _run(tmp_path, [old, user_site], wheels, imports=())
    assert not got["ok"], got
    assert "found numpy 1.20.0" in got["error"] and "numpy >= 1.24" in got["error"], got
    assert "does not replace a numpy" in got["error"]


def test_a_missing_numba_brings_its_llvmlite(tmp_path):
    site = _real(tmp_path / "site", "numpy")
    (site / "scipy").mkdir()  # a scipy that fits, so only numba is missing
    (site / "scipy" / "__init__.py").write_text('__version__ = "1.11.0"\n')
    wheels = tmp_path / "wheels"
    _fake_wheel(wheels, "numba", "0.68.1", requires=["llvmlite<0.51,>=0.50", "numpy<2.4,>=1.24"])
    _fake_wheel(wheels, "llvmlite", "0.50.0")
    _fake_wheel(wheels, "scipy", "9.9.9")
    got = _run(tmp_path, [site], wheels, imports=("numba", "llvmlite", "scipy"))
    assert got["ok"], got
    assert got["numba"][0] == "0.68.1" and got["numba"][2] and got["llvmlite"][2], got
    assert got["scipy"][0] == "1.11.0" and not got["scipy"][2]  # what fits stays


def _tag() -> str:
    return f"cp{sys.version_info.major}{sys.version_info.minor}"


# ---------------------------------------------------------------- the real thing
GENERATE = r"""
import json, sys, importlib
import bpy
env = importlib.import_module("opd.env")
env.ensure_dependencies()
import numba, numpy, scipy
cube = bpy.data.objects["Cube"]
for o in bpy.context.view_layer.objects:
    o.select_set(o is cube)
bpy.context.view_layer.objects.active = cube
cube.opd.role = "SOFT_BODY"
bpy.ops.opd.generate()
print("OPD-RESULT " + json.dumps({
    "numba": numba.__file__, "numpy": numpy.__file__, "scipy": scipy.__file__,
    "scipy_version": scipy.__version__, "particles": int(cube.opd.particle_count),
}), flush=True)
"""


@pytest.mark.blender
@pytest.mark.slow
def test_blender34_with_numba_on_its_path_but_no_scipy_generates_particles(tmp_path):
    """Issue 19's report: Debian's Blender 3.4.1, ``PYTHONPATH`` holding numba and numpy (unpacked
    from the wheels build.py bundles) but no scipy. The legacy add-on uses that numba and numpy
    and unpacks only its bundled scipy."""
    zips = harness.built_zips()
    user_path = tmp_path / "user-site"
    for dist in ("numba", "llvmlite", "numpy"):
        wheel = next(p for p in harness.WHEELS.glob(f"{dist}-*-cp311-*.whl"))
        with zipfile.ZipFile(wheel) as zf:
            zf.extractall(user_path)
    home = tmp_path / "home"
    home.mkdir()
    blender = harness.blender_34()
    proc = harness.run([blender, "-b", "--factory-startup", "--python", str(harness.SCRIPTS / "b34_install.py"), "--",
                        str(zips["legacy"])], harness.child_env(home), timeout=600)
    assert harness.result_of(proc, "installing the legacy add-on in Blender 3.4")["ok"]
    proc = harness.run([blender, "-b", "--python-expr", GENERATE],
                       harness.child_env(home, PYTHONPATH=str(user_path)), timeout=600)
    assert "No module named" not in proc.stdout + proc.stderr, proc.stdout[-3000:] + proc.stderr[-3000:]
    got = harness.result_of(proc, "generating particles in Blender 3.4 with numba but no scipy on PYTHONPATH")
    assert got["numba"].startswith(str(user_path)) and got["numpy"].startswith(str(user_path)), got
    assert got["scipy"].startswith(str(home)) and "deps-py311" in got["scipy"], got
    assert got["particles"] > 0, got
