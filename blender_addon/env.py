"""Where OPD's Python dependencies and caches live inside Blender.

Three ways the add-on can find ``opd_core`` and numba:

- **extension** (Blender 4.2+): Blender installed the numba and llvmlite wheels listed in
  ``blender_manifest.toml``; ``opd_core`` is a sub-package of the add-on folder (``build.py``
  copies it in). Nothing here touches ``sys.path``.
- **legacy add-on** (Blender 3.x): the zip carries the wheels in ``wheels/``. On first use every
  module the core needs (:data:`REQUIREMENTS`: numpy, numba with its llvmlite, scipy) is checked,
  with its version; what is missing, too old or broken is unpacked from those wheels into a
  per-user folder of its own, put first on ``sys.path``. What is there and fits is used (numba on
  Blender's path without scipy gets the bundled scipy only); numpy is unpacked only when that
  Blender has none (Debian's build), never over one it has.
- **development**: the add-on is loaded from the repository and ``opd_core`` is importable
  (``pip install -e .``).

numba's cache must point at a writable per-user folder *before* numba is imported: an
installed add-on's folder may be read-only, and numba otherwise falls back to folders that may
not exist. The core keeps its kernels in ``<that folder>/opd/<version>-<content hash>/``
(``opd_core.kernel_cache``: any edit of the core gives a new folder, old ones are pruned), and
the linux-x64 extension ships that folder for its own sources, copied there on first use.
Importing this module is cheap (no numpy, no numba).

What cannot be found is raised as :class:`MissingDependencyError`, which every operator reports
(with the fix) like the core's ``OPDError``; any other ``ImportError`` is a bug and shows its
traceback.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import re
import shutil
import sys
import zipfile
from dataclasses import dataclass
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
    """numpy, numba, scipy or the core cannot be imported here (or not in a version the core
    works with); the message names the module, the version found and needed, and the fix.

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
        remove_old_layout(folder)
    numba_config = sys.modules.get("numba.core.config")
    if numba_config is not None:
        numba_config.CACHE_DIR = str(folder)  # type: ignore[attr-defined]
    return folder


_OLD_LAYOUT = re.compile(r"^\w+_[0-9a-f]{40}$")


def remove_old_layout(folder: Path) -> list[Path]:
    """Delete the folders numba's own cache made in OPD's per-user cache folder before the core
    kept its kernels in content-keyed folders (``<source dir name>_<sha1 of its path>``, e.g.
    ``solver_3f2a...``): nothing reads them any more. Only for the add-on's own folder, never for
    a ``NUMBA_CACHE_DIR`` the user set (other programs may share that)."""
    removed: list[Path] = []
    try:
        children = list(folder.iterdir())
    except OSError:
        return removed
    for child in children:
        if _OLD_LAYOUT.match(child.name) and child.is_dir():
            shutil.rmtree(child, ignore_errors=True)
            removed.append(child)
    return removed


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


@dataclass(frozen=True)
class Requirement:
    """A module the core imports, its distribution and the oldest version it works with."""

    module: str
    minimum: str
    why: str


#: What the core imports, in the order they are checked (numba imports numpy; llvmlite comes with
#: numba, whose import checks that llvmlite and numpy fit it). The minimums are pyproject.toml's
#: (a test checks they agree).
REQUIREMENTS = (
    Requirement("numpy", "1.24", "arrays everywhere"),
    Requirement("numba", "0.59", "the solver's kernels"),
    Requirement("scipy", "1.10", "the particle generator"),
)
#: Unpacked together with the module of the key (a numba wheel needs its own llvmlite).
COMPANIONS = {"numba": ("llvmlite",)}

_dependencies_ok = False


def version_tuple(text: str) -> tuple[int, ...]:
    """``"1.26.4"`` → ``(1, 26, 4)``; ``"2.0.0rc1"`` → ``(2, 0, 0)``; ``"0.50.0dev0"`` → ``(0, 50, 0)``."""
    parts = []
    for piece in text.split("."):
        digits = ""
        for ch in piece:
            if not ch.isdigit():
                break
            digits += ch
        if not digits:
            break
        parts.append(int(digits))
        if len(digits) < len(piece):
            break
    return tuple(parts)


def satisfies(version: str, spec: str) -> bool:
    """Whether ``version`` meets a comma-separated specifier like ``">=1.24,<2.4"`` (numeric
    comparisons only; enough for the requirements wheels declare)."""
    have = version_tuple(version)
    for clause in (c.strip() for c in spec.split(",")):
        if not clause:
            continue
        op = next(o for o in (">=", "<=", "==", "!=", "~=", ">", "<", "") if clause.startswith(o))
        want = version_tuple(clause[len(op):].strip())
        width = max(len(have), len(want))
        a, b = have + (0,) * (width - len(have)), want + (0,) * (width - len(want))
        ok = {">=": a >= b, "<=": a <= b, ">": a > b, "<": a < b, "==": a == b, "!=": a != b,
              "~=": a >= b, "": True}[op]
        if not ok:
            return False
    return True


def _installed_version(module: str) -> tuple[str | None, str]:
    """(version, where) of ``module`` as ``import`` would find it now, without importing it (a
    module already imported reports its own ``__version__``)."""
    loaded = sys.modules.get(module)
    if loaded is not None:
        return getattr(loaded, "__version__", None), os.path.dirname(getattr(loaded, "__file__", "") or "")
    spec = importlib.util.find_spec(module)
    if spec is None or not spec.submodule_search_locations and spec.origin is None:
        return None, ""
    where = os.path.dirname(spec.origin) if spec.origin else next(iter(spec.submodule_search_locations or []), "")
    parent = os.path.dirname(where)
    try:
        from importlib import metadata

        for dist in metadata.distributions(path=[parent]):
            if (dist.metadata["Name"] or "").lower().replace("-", "_") == module:
                return dist.version, where
    except Exception:  # noqa: BLE001 - unreadable metadata: import it to ask
        pass
    try:
        return getattr(importlib.import_module(module), "__version__", None), where
    except ImportError:
        return None, where


@dataclass
class Problem:
    """A requirement this Python does not meet: what was found and why it does not do."""

    requirement: Requirement
    found: str | None
    where: str
    reason: str
    loaded: bool  # imported by someone else before OPD looked: cannot be replaced in this session

    def describe(self) -> str:
        r = self.requirement
        found = f"found {r.module} {self.found} in {self.where}" if self.found else f"found no {r.module}"
        return f"{r.module} >= {r.minimum} ({r.why}): {found}; {self.reason}"


def check_dependencies(imports: bool = True, preloaded: frozenset[str] = frozenset()) -> list[Problem]:
    """Every requirement this Python does not meet. The versions come from the installed
    metadata; with ``imports`` the ones that fit are imported too, so a module that is there but
    broken, or a numba that does not fit its numpy or llvmlite, counts. ``preloaded``: modules
    imported before OPD looked (by Blender or another add-on), which cannot be replaced."""
    problems = []
    for r in REQUIREMENTS:
        loaded = r.module in preloaded
        found, where = _installed_version(r.module)
        if found is None:
            problems.append(Problem(r, None, where, "missing", loaded))
            continue
        if not satisfies(found, f">={r.minimum}"):
            problems.append(Problem(r, found, where, f"older than {r.minimum}", loaded))
            continue
        if imports:
            try:
                importlib.import_module(r.module)
            except ImportError as exc:
                problems.append(Problem(r, found, where, f"it does not import: {exc}", loaded))
    return problems


def _forget_modules(names: tuple[str, ...]) -> None:
    """Drop a failed or unfit import so that the bundled copy can be imported instead."""
    for key in list(sys.modules):
        if key.split(".", 1)[0] in names:
            del sys.modules[key]


def _bundled_wheels() -> dict[str, Path]:
    """{distribution: wheel} of the bundled wheels for this Python and platform."""
    if not WHEELS_DIR.is_dir():
        return {}
    return {_wheel_tags(p.name)[0]: p for p in sorted(WHEELS_DIR.glob("*.whl")) if _wheel_fits(p.name)}


def wheel_requires(wheel: Path, dist: str) -> str | None:
    """The version specifier ``wheel`` declares for ``dist`` (``Requires-Dist``), e.g. ``">=1.24,<2.4"``."""
    with zipfile.ZipFile(wheel) as zf:
        meta = next((n for n in zf.namelist() if n.endswith(".dist-info/METADATA")), None)
        text = zf.read(meta).decode() if meta else ""
    for line in text.splitlines():
        if line.lower().startswith("requires-dist:"):
            req = line.split(":", 1)[1].split(";", 1)[0].strip()
            name = req.replace("(", " ").split()[0] if req else ""
            for sep in "<>=!~ (":
                name = name.split(sep, 1)[0]
            if name.lower() == dist:
                return req[len(name):].strip().strip("()").replace(" ", "")
    return None


def _unpack(wheel: Path) -> Path:
    """Unpack ``wheel`` into its own per-user folder (once) and return that folder."""
    tag = f"py{sys.version_info.major}{sys.version_info.minor}"
    target = user_dir(f"deps-{tag}") / wheel.name[:-4]
    stamp = target / ".done"
    if not stamp.exists():
        with zipfile.ZipFile(wheel) as zf:
            zf.extractall(target)
        stamp.write_text("ok\n")
    return target


def _fix_hint(module: str) -> str:
    py = f"{sys.version_info.major}.{sys.version_info.minor}"
    return (f"install one for Blender's Python {py} with '{sys.executable} -m pip install --target <folder> "
            f"{module}' and add <folder> to PYTHONPATH, or install the OPD extension zip in Blender 4.2 or later")


def ensure_dependencies() -> None:
    """Make every module the core needs importable in a version it works with; raise
    :class:`MissingDependencyError` naming the module, the version found, the one needed and the
    fix when that is impossible.

    What this Python already has and fits is used (Blender's numpy always: Blender and numba's
    wheels are built against it). Whatever is missing, too old or broken comes from the wheels
    this add-on carries (the legacy zip; an extension's wheels are installed by Blender), each
    unpacked once into its own per-user folder that goes first on ``sys.path``; a bundled numba
    brings its llvmlite. A bundled wheel is used only if the numpy here is one it declares it
    works with. Versions are checked before anything is imported (numba imports scipy, so an old
    scipy is replaced before numba sees it), then every module is imported once to be sure.
    """
    global _dependencies_ok
    configure_numba_cache()
    if _dependencies_ok:
        return
    preloaded = frozenset(r.module for r in REQUIREMENTS if r.module in sys.modules)
    unpacked: list[Path] = []
    for imports in (False, True):
        problems = check_dependencies(imports, preloaded)
        if problems:
            _use_bundled(problems, unpacked)
    still = check_dependencies(True, preloaded)
    if still:
        raise MissingDependencyError(
            "OPD unpacked its bundled " + ", ".join(w.name for w in unpacked) + " into "
            + str(user_dir(f"deps-py{sys.version_info.major}{sys.version_info.minor}")) + ", but OPD needs "
            + "; ".join(p.describe() for p in still) + ": delete that folder and retry, or "
            + _fix_hint(still[0].requirement.module))
    _dependencies_ok = True


def _use_bundled(problems: list[Problem], unpacked: list[Path]) -> None:
    """Put the bundled wheels for ``problems`` first on ``sys.path`` (``unpacked`` collects
    them); raise :class:`MissingDependencyError` for what they cannot fix."""
    wheels = _bundled_wheels()
    numpy_problem = next((p for p in problems if p.requirement.module == "numpy"), None)
    if numpy_problem is not None and numpy_problem.found is not None:
        raise MissingDependencyError(
            f"OPD needs {numpy_problem.describe()}; OPD does not replace a numpy this Blender has "
            f"(Blender and its add-ons are built against it): use a Blender whose numpy is "
            f"{numpy_problem.requirement.minimum} or newer, or remove the old numpy from PYTHONPATH")
    fixes: list[Path] = []
    for p in problems:
        module = p.requirement.module
        if p.loaded and p.found is not None:
            raise MissingDependencyError(
                f"OPD needs {p.describe()}; it was imported before OPD looked (by Blender or another add-on), "
                f"so OPD cannot use its own copy in this session: disable that add-on and restart Blender, or "
                f"{_fix_hint(module)}")
        if module not in wheels:
            raise MissingDependencyError(
                f"OPD needs {p.describe()}; this add-on carries no {module} wheel for Blender's Python "
                f"{sys.version_info.major}.{sys.version_info.minor} on this platform: {_fix_hint(module)}")
        if wheels[module] in unpacked:
            return  # the bundled copy is there already and does not do either: reported by the caller
        for dist in (module, *COMPANIONS.get(module, ())):
            if dist in wheels and wheels[dist] not in fixes:
                fixes.append(wheels[dist])
    if numpy_problem is None:
        import numpy

        for wheel in fixes:
            need = wheel_requires(wheel, "numpy")
            if need and not satisfies(numpy.__version__, need):
                raise MissingDependencyError(
                    f"OPD needs {_wheel_tags(wheel.name)[0]} and its bundled {wheel.name} needs numpy {need}, "
                    f"but this Blender's numpy is {numpy.__version__} ({os.path.dirname(numpy.__file__ or '')}): "
                    f"{_fix_hint(_wheel_tags(wheel.name)[0])}")
    for wheel in fixes:
        folder = str(_unpack(wheel))
        if folder in sys.path:
            sys.path.remove(folder)
        sys.path.insert(0, folder)
        unpacked.append(wheel)
    _forget_modules(tuple({_wheel_tags(w.name)[0] for w in fixes}))
    importlib.invalidate_caches()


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
    """Whether numba's cache holds solver kernels compiled from the core installed now.

    Then the first bake of a session loads them (1-2 s); otherwise it compiles (23-30 s). The
    core's cache (``opd_core.kernel_cache``) is keyed by the content of its sources, so any
    kernel in this key's folder was compiled from these sources, here or by ``build.py`` (the
    linux-x64 extension ships them). A guess for an estimate only: a scene that needs kernels
    no earlier bake used compiles those.
    """
    return bool(core_module("kernel_cache").holds("solver"))


def first_compile_pending() -> bool:
    """True until the first bake of this Blender session has compiled the kernels."""
    return not _compiled


def mark_compiled() -> None:
    global _compiled
    _compiled = True
