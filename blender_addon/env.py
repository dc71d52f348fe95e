"""Where OPD's Python dependencies and caches live inside Blender.

Three ways the add-on can find ``opd_core`` and numba:

- **extension** (Blender 4.2+): Blender installed the numba and llvmlite wheels listed in
  ``blender_manifest.toml``; ``opd_core`` is a sub-package of the add-on folder (``build.py``
  copies it in). Nothing here touches ``sys.path``.
- **legacy add-on** (Blender 3.x): the zip carries the wheels in ``wheels/``; on first use they are
  unpacked into a per-user folder which is put on ``sys.path``. numpy is unpacked only when that
  Blender has none (Debian's build).
- **development**: the add-on is loaded from the repository and ``opd_core`` is importable
  (``pip install -e .``).

numba's cache must point at a writable per-user folder *before* numba is imported: an
installed add-on's folder may be read-only, and numba otherwise falls back to folders that may
not exist.  Importing this module is cheap (no numpy, no numba).

What cannot be found is raised as :class:`MissingDependencyError`, which every operator reports
(with the fix) like the core's ``OPDError``; any other ``ImportError`` is a bug and shows its
traceback.
"""

from __future__ import annotations

import importlib
import os
import sys
import zipfile
from pathlib import Path
from types import ModuleType
from typing import Any

ADDON_DIR = Path(__file__).resolve().parent
WHEELS_DIR = ADDON_DIR / "wheels"
#: The add-on's package name: ``opd`` (legacy), ``bl_ext.<repo>.opd`` (extension) or
#: ``blender_addon`` (development).
PACKAGE = __package__ or "blender_addon"

_core: ModuleType | None = None
_compiled = False


class MissingDependencyError(ImportError):
    """numba, numpy or the core cannot be imported here; the message says how to install them.

    An ``ImportError`` (so scripts that catch that still do), but its own type so that operators
    report exactly this and let every other ``ImportError`` through as the bug it is. It lives here,
    not in the core, because it must be raised and caught when the core cannot be imported.
    """


def user_dir(sub: str) -> Path:
    """A writable per-user folder for OPD's data (``sub`` is created)."""
    path: Path | None = None
    try:
        import bpy

        if hasattr(bpy.utils, "extension_path_user") and PACKAGE.startswith("bl_ext."):
            path = Path(bpy.utils.extension_path_user(PACKAGE, path=sub, create=True))
        else:
            path = Path(bpy.utils.user_resource("CONFIG", path="opd")) / sub
    except Exception:  # noqa: BLE001 - no bpy (pure tests) or an unusual build: use ~/.cache
        path = None
    if path is None:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        path = Path(base) / "opd" / sub
    path.mkdir(parents=True, exist_ok=True)
    return path


def configure_numba_cache() -> Path:
    """Point numba's cache at the per-user folder; returns the folder.

    Respects a ``NUMBA_CACHE_DIR`` the user already set. If numba was imported before (another
    add-on), its config is updated too: numba reads ``config.CACHE_DIR`` when a cache is created.
    """
    current = os.environ.get("NUMBA_CACHE_DIR")
    if current:
        folder = Path(current)
        folder.mkdir(parents=True, exist_ok=True)
    else:
        folder = user_dir("numba_cache")
        os.environ["NUMBA_CACHE_DIR"] = str(folder)
    numba_config = sys.modules.get("numba.core.config")
    if numba_config is not None:
        numba_config.CACHE_DIR = str(folder)  # type: ignore[attr-defined]
    return folder


def _wheel_tags(name: str) -> tuple[str, str, str]:
    """(distribution, python tag, platform tag) from a wheel file name."""
    parts = name[:-4].split("-")
    return parts[0].lower(), parts[-3], parts[-1]


def _wheel_fits(name: str) -> bool:
    _, py_tag, plat = _wheel_tags(name)
    want = f"cp{sys.version_info.major}{sys.version_info.minor}"
    if want not in py_tag.split(".") and py_tag not in ("py3", "py2.py3"):
        return False
    if sys.platform.startswith("linux"):
        return "linux" in plat
    if sys.platform == "win32":
        return "win" in plat
    if sys.platform == "darwin":
        import platform

        arch = "arm64" if platform.machine() == "arm64" else "x86_64"
        return "macosx" in plat and (arch in plat or "universal2" in plat)
    return False


def _importable(module: str) -> bool:
    try:
        importlib.import_module(module)
    except ImportError:
        return False
    return True


def ensure_dependencies() -> None:
    """Make numba (and numpy) importable; raise :class:`MissingDependencyError` with the fix if impossible.

    Only the legacy add-on unpacks anything; an extension or a development checkout finds numba
    where Blender or pip put it.
    """
    configure_numba_cache()
    have_numpy = _importable("numpy")
    if have_numpy and _importable("numba"):
        return
    wheels = sorted(p for p in WHEELS_DIR.glob("*.whl") if _wheel_fits(p.name)) if WHEELS_DIR.is_dir() else []
    if not wheels:
        missing = "numba" if have_numpy else "numpy and numba"
        raise MissingDependencyError(
            f"OPD needs {missing} for Blender's Python {sys.version_info.major}.{sys.version_info.minor} "
            f"and this add-on carries no wheels for it; install them with "
            f"'{sys.executable} -m pip install --target <folder> numba' and add <folder> to "
            f"PYTHONPATH, or install the OPD extension zip in Blender 4.2 or later"
        )
    tag = f"py{sys.version_info.major}{sys.version_info.minor}"
    target = user_dir(f"deps-{tag}")
    for wheel in wheels:
        dist = _wheel_tags(wheel.name)[0]
        if dist == "numpy" and have_numpy:
            continue  # Blender's own numpy wins; numba wheels are built against its ABI range
        stamp = target / f".{wheel.name}.done"
        if not stamp.exists():
            with zipfile.ZipFile(wheel) as zf:
                zf.extractall(target)
            stamp.write_text("ok\n")
    if str(target) not in sys.path:
        sys.path.insert(0, str(target))
    importlib.invalidate_caches()
    if not _importable("numba"):
        raise MissingDependencyError(f"OPD unpacked numba into {target} but it does not import; delete that folder and retry")


def _core_name() -> str:
    """Import name of the core: the copy bundled in the add-on, else an installed one."""
    return f"{PACKAGE}.opd_core" if (ADDON_DIR / "opd_core" / "__init__.py").exists() else "opd_core"


def _import_core(name: str) -> ModuleType:
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if exc.name != _core_name():
            raise  # a module missing inside the core is a bug, not the user's setup
        raise MissingDependencyError(
            f"OPD's core (opd_core) is neither bundled in {ADDON_DIR} nor installed; install the OPD "
            f"extension zip or the legacy add-on zip, or run 'pip install -e .' in a checkout"
        ) from exc


def core() -> ModuleType:
    """The ``opd_core`` package, with numba and numpy importable (unpacked first if need be)."""
    global _core
    if _core is None:
        ensure_dependencies()
        _core = _import_core(_core_name())
        forget_multiprocessing_main()
    return _core


def core_module(name: str) -> Any:
    """A sub-module of the core, e.g. ``core_module("bake")``."""
    pkg = core()
    return importlib.import_module(f"{pkg.__name__}.{name}")


def light_core_module(name: str) -> Any:
    """A numpy-free sub-module of the core (``defaults``, ``errors``, ``filenames``), without
    unpacking anything: for registering the properties and for reporting that numpy or numba is
    missing. Any other module needs :func:`core_module`."""
    return _import_core(f"{_core_name()}.{name}")


def opd_error() -> type[Exception]:
    """The core's ``OPDError``: what operators report instead of raising."""
    error: type[Exception] = light_core_module("errors").OPDError
    return error


def forget_multiprocessing_main() -> None:
    """Drop multiprocessing's ``__mp_main__`` alias of ``__main__``.

    numba's parallel kernels import :mod:`multiprocessing`, which aliases ``sys.modules["__main__"]``
    as ``__mp_main__``. Blender 3.x replaces its ``__main__`` after running a script, and on exit
    ``addon_utils.disable_all`` calls ``getattr`` on every module in ``sys.modules``: the stale alias
    then crashes Blender (SIGSEGV, measured with Debian's 3.4.1 after any ``parallel=True`` call).
    Only the "spawn" start method reads the alias, in child processes; Blender never spawns OPD.
    """
    sys.modules.pop("__mp_main__", None)


def solver_cache_warm() -> bool:
    """Whether numba's cache holds the solver's kernels, compiled from the core installed now.

    Then the first bake of a session loads them (1-2 s); otherwise it compiles (23-30 s). numba
    keeps a function's cache in ``<NUMBA_CACHE_DIR>/<dir name>_<sha1 of the dir>/`` as
    ``<module>.<function>-<line>.py<ver>.nbi`` (``numba.core.caching._CacheLocator``); an index
    older than its source file is stale (a reinstalled add-on has new file times). A guess for an
    estimate only: a scene that needs kernels no earlier bake used compiles those.
    """
    import hashlib

    folder = os.environ.get("NUMBA_CACHE_DIR")
    if not folder:
        return False
    source_dir = os.path.abspath(os.path.join(os.path.dirname(importlib.import_module(_core_name()).__file__ or ""),
                                              "solver"))
    cache = Path(folder) / f"solver_{hashlib.sha1(source_dir.encode()).hexdigest()}"
    indexes = list(cache.glob("*.nbi")) if cache.is_dir() else []
    if not indexes:
        return False
    for index in indexes:
        source = Path(source_dir) / (index.name.split(".", 1)[0] + ".py")
        try:
            if source.is_file() and index.stat().st_mtime < source.stat().st_mtime:
                return False
        except OSError:
            return False
    return True


def first_compile_pending() -> bool:
    """True until the first bake of this Blender session has compiled the kernels."""
    return not _compiled


def mark_compiled() -> None:
    global _compiled
    _compiled = True
