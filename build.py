#!/usr/bin/env python3
"""Build OPD's installable Blender packages into ``dist/``.

    python build.py                                   # this machine's platform
    python build.py --platform linux-x64 windows-x64  # one zip per platform
    python build.py --platform all --wheels-dir ~/opd-wheels   # reuse / fill a local wheel folder
    python build.py --offline --wheels-dir DIR        # no network: only the wheels in DIR

Outputs, per platform ``P`` (``linux_x64``, ``windows_x64``, ``macos_arm64``, ``macos_x64``):

- ``dist/opd-<version>-P.zip``: a Blender 4.2+ extension. ``blender_manifest.toml`` at the top,
  the add-on modules, ``opd_core/`` copied in, and ``wheels/`` with only that platform's numba,
  llvmlite (and scipy, which the generator imports) for Blender's Python 3.11, listed under
  ``wheels``. No numpy: Blender ships it.
- ``dist/opd-<version>-P-legacy.zip``: one top-level ``opd/`` folder with ``bl_info`` for
  Blender 3.x (Preferences ▸ Add-ons ▸ Install). The wheels for each ``--legacy-python`` are
  inside, plus numpy, which is unpacked on first use only where that Blender has none.

The extension for the platform the build runs on (linux-x64 here) also ships numba's cache of
every kernel the default scenes use, compiled for a portable CPU of that platform
(``opd_core/_kernel_cache/<version>-<content hash>/``; ``scripts/build_kernel_cache.py`` builds
and checks it, see :mod:`opd_core.kernel_cache`): a fresh install's first bake loads its kernels
instead of compiling them for most of a minute. It needs numba, numpy and scipy in the Python that
runs the build, the same numba and Python version as the extension's wheels, and about two
minutes (kept in ``.cache/kernel-cache-build`` between builds of an unchanged core);
``--no-kernel-cache`` leaves it out.

Wheels come from ``pip download`` with hash checking: the expected SHA-256 of each file is taken
from the package index's JSON simple API (PEP 691) and handed to pip as ``--hash``; the verified hashes are kept in
``<wheels-dir>/SHA256SUMS`` so an offline build from that folder is verified too. The zips hold
no tests, caches or build leftovers. Needs only the Python standard library and pip.
"""

from __future__ import annotations

import argparse
import email.parser
import hashlib
import json
import platform as _platform
import re
import shutil
import subprocess
import sys
import tempfile
import urllib.request
import zipfile
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent
ADDON = ROOT / "blender_addon"
CORE = ROOT / "opd_core"

#: Blender platform name → pip platform tags (newest first; pip expands macOS versions downwards).
#: glibc 2.28 is Blender 4.2+'s own minimum on Linux; macOS 12 is the oldest release numba 0.68's
#: arm64 wheels support (Blender itself runs on 11.2+), so wheels needing a newer macOS are skipped.
PLATFORMS: dict[str, list[str]] = {
    "linux-x64": ["manylinux_2_28_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64"],
    "windows-x64": ["win_amd64"],
    "macos-arm64": ["macosx_12_0_arm64"],
    "macos-x64": ["macosx_12_0_x86_64"],
}
EXTENSION_PYTHON = "3.11"  # Blender 4.2 - 5.0
DEFAULT_LEGACY_PYTHONS = ("3.10", "3.11")  # official Blender 3.1-3.6; Debian's 3.4 uses 3.11
EXCLUDE_DIRS = {"__pycache__", "tests", ".pytest_cache", ".mypy_cache", "wheels", "opd_core", ".git"}
EXCLUDE_SUFFIXES = (".pyc", ".pyo", ".orig", ".rej", ".tmp", ".blend1", "~")
#: The import name of the core in the extension as "Install from Disk" installs it (the
#: ``user_default`` repository). numba's cache files name the modules they import, so the shipped
#: cache is built under this name; installed elsewhere the kernels compile on first use as before.
EXTENSION_CORE_PACKAGE = "bl_ext.user_default.opd.opd_core"
KERNEL_CACHE_DIR = "_kernel_cache"  # opd_core.kernel_cache.SHIPPED_DIR_NAME


def this_platform() -> str:
    machine = _platform.machine().lower()
    if sys.platform.startswith("linux") and machine in ("x86_64", "amd64"):
        return "linux-x64"
    if sys.platform == "win32":
        return "windows-x64"
    if sys.platform == "darwin":
        return "macos-arm64" if machine == "arm64" else "macos-x64"
    raise SystemExit(f"error: no Blender platform for {sys.platform}/{machine}; pass --platform")


def version() -> str:
    text = (CORE / "__init__.py").read_text()
    m = re.search(r'__version__\s*=\s*"([^"]+)"', text)
    if not m:
        raise SystemExit("error: opd_core/__init__.py has no __version__")
    return m.group(1)


def core_needs_scipy() -> bool:
    """True if any core module the add-on can import uses scipy."""
    for path in CORE.rglob("*.py"):
        if "report" in path.relative_to(CORE).parts:
            continue
        if re.search(r"^\s*(from|import)\s+scipy\b", path.read_text(), re.M):
            return True
    return False


# ------------------------------------------------------------------ wheels
@dataclass(frozen=True)
class Wheel:
    path: Path

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def dist(self) -> str:
        return self.name.split("-")[0].lower()


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _read_sums(folder: Path) -> dict[str, str]:
    sums: dict[str, str] = {}
    file = folder / "SHA256SUMS"
    if file.exists():
        for line in file.read_text().splitlines():
            if line.strip():
                digest, name = line.split(None, 1)
                sums[name.strip()] = digest
    return sums


def _write_sums(folder: Path, sums: dict[str, str]) -> None:
    (folder / "SHA256SUMS").write_text("".join(f"{d}  {n}\n" for n, d in sorted(sums.items())))


def _pypi_hashes(dist: str, ver: str) -> list[str]:
    """SHA-256 of every wheel of ``dist`` ``ver`` from the package index (PEP 691 JSON simple API)."""
    url = f"https://pypi.org/simple/{dist}/"
    req = urllib.request.Request(url, headers={"Accept": "application/vnd.pypi.simple.v1+json"})
    with urllib.request.urlopen(req, timeout=120) as resp:  # noqa: S310 - fixed https URL
        data = json.load(resp)
    prefix = f"{dist}-{ver}-"
    return [f["hashes"]["sha256"] for f in data["files"]
            if f["filename"].lower().startswith(prefix) and f["filename"].endswith(".whl") and "sha256" in f["hashes"]]


def _wheel_requires(wheel: Path) -> list[str]:
    with zipfile.ZipFile(wheel) as zf:
        meta = next(n for n in zf.namelist() if n.endswith(".dist-info/METADATA"))
        msg = email.parser.Parser().parsestr(zf.read(meta).decode())
    return msg.get_all("Requires-Dist") or []


def _matches(name: str, dist: str, py: str, tags: list[str]) -> bool:
    """Does wheel file ``name`` hold ``dist`` for CPython ``py`` on one of the platform ``tags``?"""
    parts = name[:-4].split("-")
    if parts[0].lower() != dist or len(parts) < 5:
        return False
    cp = "cp" + py.replace(".", "")
    if cp not in parts[-3].split("."):
        return False
    mac = re.fullmatch(r"macosx_(\d+)_(\d+)_(\w+)", tags[0])
    for plat in parts[-1].split("."):
        if plat in tags:
            return True
        m = re.fullmatch(r"macosx_(\d+)_(\d+)_(\w+)", plat)
        if mac and m and m.group(3) in (mac.group(3), "universal2") and \
                (int(m.group(1)), int(m.group(2))) <= (int(mac.group(1)), int(mac.group(2))):
            return True
        if tags[0].startswith("manylinux") and plat.startswith("manylinux") and plat.endswith("x86_64"):
            return True
    return False


def fetch_wheel(spec: str, py: str, tags: list[str], folder: Path, offline: bool) -> Wheel:
    """One verified wheel for ``spec`` (e.g. ``numba==0.68.1`` or ``llvmlite<0.51,>=0.50``)."""
    dist = re.split(r"[<>=!~ ;]", spec, 1)[0].lower()
    folder.mkdir(parents=True, exist_ok=True)
    sums = _read_sums(folder)
    pinned = re.fullmatch(r"[\w.-]+==([\w.]+)", spec.strip())
    local = sorted(p for p in folder.glob("*.whl") if _matches(p.name, dist, py, tags)
                   and (not pinned or p.name.split("-")[1] == pinned.group(1)))
    if local and (offline or local[-1].name in sums):
        wheel = local[-1]
    elif offline:
        raise SystemExit(f"error: --offline and no {dist} wheel for Python {py} {tags[0]} in {folder}; "
                         f"run once with network or put the wheel there")
    else:
        with tempfile.TemporaryDirectory() as tmp:
            base = ["--no-deps", "--only-binary=:all:", "--python-version", py, "--implementation", "cp",
                    "--abi", "cp" + py.replace(".", "")] + [a for t in tags for a in ("--platform", t)]
            # resolve which file pip picks, then download it again with its PyPI hash enforced
            subprocess.run([sys.executable, "-m", "pip", "download", "--quiet", "--disable-pip-version-check",
                            *base, "-d", tmp, spec], check=True)
            got = next(Path(tmp).glob("*.whl"))
            ver = got.name.split("-")[1]
            hashes = _pypi_hashes(dist, ver)
            req = Path(tmp) / "req.txt"
            req.write_text(f"{dist}=={ver} " + " ".join(f"--hash=sha256:{h}" for h in hashes) + "\n")
            dest = Path(tmp) / "verified"
            subprocess.run([sys.executable, "-m", "pip", "download", "--quiet", "--disable-pip-version-check",
                            "--require-hashes", *base, "-d", str(dest), "-r", str(req)], check=True)
            verified = next(dest.glob("*.whl"))
            digest = _sha256(verified)
            if digest not in hashes:
                raise SystemExit(f"error: {verified.name}: SHA-256 {digest} is not one PyPI lists")
            wheel = folder / verified.name
            shutil.copyfile(verified, wheel)
            sums[wheel.name] = digest
            _write_sums(folder, sums)
    digest = _sha256(wheel)
    if wheel.name in sums and sums[wheel.name] != digest:
        raise SystemExit(f"error: {wheel}: SHA-256 {digest} does not match {folder / 'SHA256SUMS'}; "
                         f"delete the file and build again")
    if wheel.name not in sums:
        print(f"warning: {wheel.name} has no recorded hash in {folder}/SHA256SUMS; trusting the local file",
              file=sys.stderr)
    return Wheel(wheel)


def platform_wheels(plat: str, py: str, folder: Path, offline: bool, numba_spec: str,
                    with_numpy: bool) -> list[Wheel]:
    tags = PLATFORMS[plat]
    numba = fetch_wheel(numba_spec, py, tags, folder, offline)
    llvm_spec = next((r.split(";")[0].replace(" ", "").replace("(", "").replace(")", "")
                      for r in _wheel_requires(numba.path) if r.lower().startswith("llvmlite")), "llvmlite")
    wheels = [numba, fetch_wheel(llvm_spec, py, tags, folder, offline)]
    if core_needs_scipy():
        wheels.append(fetch_wheel("scipy", py, tags, folder, offline))
    if with_numpy:
        wheels.append(fetch_wheel("numpy<2", py, tags, folder, offline))
    return wheels


# ------------------------------------------------------------------ zips
def _source_files(base: Path, skip_dirs: set[str]) -> list[Path]:
    files = []
    for path in sorted(base.rglob("*")):
        rel = path.relative_to(base)
        if any(part in skip_dirs or part.startswith(".") for part in rel.parts[:-1]):
            continue
        if path.is_dir() or path.name.startswith(".") or path.name.endswith(EXCLUDE_SUFFIXES):
            continue
        files.append(path)
    return files


def _core_files() -> list[Path]:
    return [p for p in _source_files(CORE, {"__pycache__"}) if p.suffix in (".py", ".toml", ".json", ".txt")]


def _write(zf: zipfile.ZipFile, arcname: str, data: bytes) -> None:
    info = zipfile.ZipInfo(arcname, date_time=(2024, 1, 1, 0, 0, 0))  # reproducible
    info.compress_type = zipfile.ZIP_STORED if arcname.endswith(".whl") else zipfile.ZIP_DEFLATED
    info.external_attr = 0o644 << 16
    zf.writestr(info, data)


def manifest(plat: str, wheels: list[Wheel]) -> str:
    text = (ADDON / "blender_manifest.toml").read_text()
    listed = ",\n".join(f'    "./wheels/{w.name}"' for w in wheels)
    text = re.sub(r"^wheels\s*=\s*\[[^\]]*\]", f"wheels = [\n{listed},\n]", text, flags=re.M)
    text = re.sub(r'^version\s*=\s*"[^"]*"', f'version = "{version()}"', text, flags=re.M)
    text = text.replace("[build]", f'platforms = ["{plat}"]\n\n[build]', 1)
    return text


def kernel_cache_unavailable(plat: str, wheels: list[Wheel]) -> str | None:
    """Why this build cannot make the shipped kernel cache for ``plat`` (None: it can)."""
    if plat != this_platform():
        return f"it is compiled on the platform it is for, and this is {this_platform()}"
    if f"{sys.version_info.major}.{sys.version_info.minor}" != EXTENSION_PYTHON:
        return f"it is compiled by Python {EXTENSION_PYTHON} (Blender's), and this is {sys.version.split()[0]}"
    try:
        from importlib.metadata import version as dist_version

        here = {d: dist_version(d) for d in ("numba", "numpy", "scipy")}
    except Exception as exc:  # noqa: BLE001 - not installed here
        return f"numba, numpy and scipy must be installed in this Python ({exc})"
    shipped = next(w.name.split("-")[1] for w in wheels if w.dist == "numba")
    if here["numba"] != shipped:
        return f"numba {shipped} is shipped but numba {here['numba']} is installed here"
    return None


def build_kernel_cache(out: Path, work: Path | None) -> Path:
    """numba's cache of the core's kernels (``scripts/build_kernel_cache.py``): ``out/<key>/``."""
    with tempfile.TemporaryDirectory(prefix="opd-build-core-") as tmp:
        staged = Path(tmp) / "opd_core"
        for path in _core_files():
            dest = staged / path.relative_to(CORE)
            dest.parent.mkdir(parents=True, exist_ok=True)
            dest.write_bytes(path.read_bytes())
        cmd = [sys.executable, str(ROOT / "scripts" / "build_kernel_cache.py"), str(staged), EXTENSION_CORE_PACKAGE,
               str(out)] + (["--work", str(work)] if work is not None else [])
        proc = subprocess.run(cmd, capture_output=True, text=True)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("OPD-KERNEL-CACHE ")]
    if proc.returncode != 0 or not lines:
        raise SystemExit(f"error: building the kernel cache failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    info = json.loads(lines[-1][len("OPD-KERNEL-CACHE "):])
    print(f"kernel cache {info['key']}: {info['fill']['compiled']} kernels compiled for a generic CPU, "
          f"{info['files']} files, {info['bytes'] / 1e6:.1f} MB; a fresh process here loaded "
          f"{info['check']['loaded']} and compiled {info['check']['compiled']}", file=sys.stderr)
    return out / info["key"]


def build_extension(plat: str, wheels: list[Wheel], out: Path, kernel_cache: Path | None = None) -> Path:
    target = out / f"opd-{version()}-{plat.replace('-', '_')}.zip"
    with zipfile.ZipFile(target, "w") as zf:
        for path in _source_files(ADDON, EXCLUDE_DIRS):
            rel = path.relative_to(ADDON).as_posix()
            data = manifest(plat, wheels).encode() if rel == "blender_manifest.toml" else path.read_bytes()
            _write(zf, rel, data)
        for path in _core_files():
            _write(zf, "opd_core/" + path.relative_to(CORE).as_posix(), path.read_bytes())
        if kernel_cache is not None:
            for path in sorted(p for p in kernel_cache.rglob("*") if p.is_file()):
                rel = path.relative_to(kernel_cache.parent).as_posix()
                _write(zf, f"opd_core/{KERNEL_CACHE_DIR}/{rel}", path.read_bytes())
        for w in wheels:
            _write(zf, f"wheels/{w.name}", w.path.read_bytes())
    return target


def build_legacy(plat: str, wheels: list[Wheel], out: Path) -> Path:
    target = out / f"opd-{version()}-{plat.replace('-', '_')}-legacy.zip"
    with zipfile.ZipFile(target, "w") as zf:
        for path in _source_files(ADDON, EXCLUDE_DIRS):
            rel = path.relative_to(ADDON).as_posix()
            if rel == "blender_manifest.toml":
                continue  # a manifest would make 4.2+ treat the folder as an extension
            _write(zf, f"opd/{rel}", path.read_bytes())
        for path in _core_files():
            _write(zf, "opd/opd_core/" + path.relative_to(CORE).as_posix(), path.read_bytes())
        for w in wheels:
            _write(zf, f"opd/wheels/{w.name}", w.path.read_bytes())
    return target


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--platform", nargs="+", default=None,
                        help=f"platforms: {', '.join(PLATFORMS)} or all (default: this machine's)")
    parser.add_argument("--wheels-dir", type=Path, default=ROOT / ".cache" / "wheels",
                        help="folder of wheels: reused, filled by pip download (default .cache/wheels)")
    parser.add_argument("--offline", action="store_true", help="use only the wheels in --wheels-dir")
    parser.add_argument("--out", type=Path, default=ROOT / "dist", help="output folder (default dist/)")
    parser.add_argument("--numba", default=None,
                        help="numba requirement (default: the installed version, else the newest for each platform)")
    parser.add_argument("--legacy-python", nargs="*", default=list(DEFAULT_LEGACY_PYTHONS),
                        help="Python versions of the Blender 3.x builds the legacy zip serves (none: skip it)")
    parser.add_argument("--no-kernel-cache", action="store_true",
                        help="do not ship numba's cache of the kernels in this platform's extension")
    parser.add_argument("--kernel-cache-work", type=Path, default=ROOT / ".cache" / "kernel-cache-build",
                        help="numba cache folder kept between builds (default .cache/kernel-cache-build)")
    args = parser.parse_args(argv)

    plats = args.platform or [this_platform()]
    if plats == ["all"]:
        plats = list(PLATFORMS)
    for p in plats:
        if p not in PLATFORMS:
            parser.error(f"unknown platform {p!r}; choose from {', '.join(PLATFORMS)} or all")
    numba_spec = args.numba
    if numba_spec is None:
        try:
            from importlib.metadata import version as dist_version

            numba_spec = f"numba=={dist_version('numba')}"
        except Exception:  # noqa: BLE001 - not installed here
            numba_spec = "numba>=0.59"
    args.out.mkdir(parents=True, exist_ok=True)
    for plat in plats:
        spec = numba_spec
        try:
            wheels = platform_wheels(plat, EXTENSION_PYTHON, args.wheels_dir, args.offline, spec, False)
        except (subprocess.CalledProcessError, SystemExit):
            if args.numba is not None:
                raise
            spec = "numba>=0.59"  # e.g. macOS x64, where the newest numba has no wheels
            print(f"note: {numba_spec} has no wheel for {plat}; using the newest numba that has one",
                  file=sys.stderr)
            wheels = platform_wheels(plat, EXTENSION_PYTHON, args.wheels_dir, args.offline, spec, False)
        kernel_cache = None
        why_not = "--no-kernel-cache" if args.no_kernel_cache else kernel_cache_unavailable(plat, wheels)
        if why_not is None:
            with tempfile.TemporaryDirectory(prefix="opd-kernel-cache-") as tmp:
                kernel_cache = build_kernel_cache(Path(tmp), args.kernel_cache_work)
                print(build_extension(plat, wheels, args.out, kernel_cache))
        else:
            if plat == this_platform() and not args.no_kernel_cache:
                print(f"note: the {plat} extension ships no kernel cache: {why_not}", file=sys.stderr)
            print(build_extension(plat, wheels, args.out))
        if args.legacy_python:
            legacy: list[Wheel] = []
            for py in args.legacy_python:
                legacy += platform_wheels(plat, py, args.wheels_dir, args.offline, spec, True)
            print(build_legacy(plat, legacy, args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
