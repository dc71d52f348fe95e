"""numba's on-disk cache of OPD's kernels, keyed by the content of the whole core.

numba's own ``cache=True`` keeps a kernel's machine code beside a stamp of the kernel's *own*
source file, in a folder named after that file's absolute path. Two things go wrong with that:

- a kernel inlines the kernels it calls (often from another module) and freezes module globals
  as constants, so a hand edit of ``linalg.py`` leaves every caller's cached code stale, and numba
  loads it;
- a cache built elsewhere (``build.py`` ships one in the linux-x64 extension) is never found,
  because the folder name hashes the absolute path of the sources.

So every OPD kernel gets a :class:`KernelCache` instead (:func:`cached`, called by the
decorators of :mod:`opd_core.jit`), whose folder is ``<base>/opd/<version>-<key>/<package>/``
and whose source stamp is that key: the SHA-256 of the core's version and of every ``.py`` file of
the package (names and bytes; 70 files, ~2 ms per import). Any edit anywhere in the core gives a
new folder, the version is in its name, and the folder does not depend on where the core is
installed or on file times. ``<base>`` is ``NUMBA_CACHE_DIR`` when set (the Blender add-on sets it
to a per-user folder, tests and CI to theirs), else numba's user-wide cache folder
(``~/.cache/numba`` on Linux). numba still checks its own version, the Python version and each
kernel's bytecode and signature.

Old keys are pruned when a key is first used: the :data:`KEEP_OTHER_KEYS` most recently used
other keys stay (two Blender versions, or two checkouts sharing a folder, do not evict each other
on every start), the rest are deleted. Only folders named like a key are touched.

**The shipped cache.** A core with a ``_kernel_cache/<key>/`` folder beside this file (``build.py``
puts it in the linux-x64 extension: every kernel the default scenes use, compiled for numba's
portable CPU, ``NUMBA_CPU_NAME=generic`` with no extra features) copies it into the per-user key
folder the first time that key is used. numba keys each compiled kernel by the CPU it was
compiled for as well; :class:`KernelCache` loads the kernel for this machine's CPU when there is
one and otherwise the portable one (same target triple), which runs on any CPU of that
architecture. A kernel compiled here is saved for this CPU as usual.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

from numba.core import config as numba_config
from numba.core.caching import CompileResultCacheImpl, FunctionCache, _CacheLocator
from numba.core.dispatcher import Dispatcher

from . import __version__

PACKAGE_DIR = Path(__file__).resolve().parent
#: Folder beside this file that holds a shipped cache, one sub-folder per key.
SHIPPED_DIR_NAME = "_kernel_cache"
#: Other keys kept besides the one in use (the most recently used ones).
KEEP_OTHER_KEYS = 2
#: numba's CPU name and features of the shipped cache (``NUMBA_CPU_NAME``/``NUMBA_CPU_FEATURES``).
PORTABLE_CPU = ("generic", "")
_KEY_NAME = re.compile(r"^[0-9][\w.+]*-[0-9a-f]{16}$")
_STAMP = ".last-used"
_SEEDED = ".seeded"

_key: str | None = None
_key_dir: Path | None = None
_kernels: list[Any] = []


def source_key(package_dir: Path = PACKAGE_DIR, version: str = __version__) -> str:
    """``<version>-<16 hex digits>``: the version and a SHA-256 of every ``.py`` file under
    ``package_dir`` (relative names and bytes, in sorted order; ``__pycache__``, hidden folders and
    a shipped cache are skipped, as ``build.py`` leaves them out of the zips)."""
    h = hashlib.sha256(version.encode() + b"\0")
    root = str(package_dir)
    entries = []
    for folder, dirs, files in os.walk(root):
        dirs[:] = [d for d in dirs if d != "__pycache__" and d != SHIPPED_DIR_NAME and not d.startswith(".")]
        rel = os.path.relpath(folder, root).replace(os.sep, "/")
        entries += [(f if rel == "." else f"{rel}/{f}", os.path.join(folder, f))
                    for f in files if f.endswith(".py") and not f.startswith(".")]
    for name, path in sorted(entries):
        with open(path, "rb") as f:
            data = f.read()
        h.update(name.encode() + b"\0" + len(data).to_bytes(8, "little") + data)
    return f"{version}-{h.hexdigest()[:16]}"


def cache_base() -> Path:
    """``<NUMBA_CACHE_DIR or numba's user-wide cache folder>/opd``: where the key folders live."""
    base = numba_config.CACHE_DIR
    if not base:
        from numba.misc.appdirs import AppDirs

        base = AppDirs(appname="numba", appauthor=False).user_cache_dir
    return Path(base) / "opd"


def key() -> str:
    """This core's cache key (computed once per process)."""
    global _key
    if _key is None:
        _key = source_key()
    return _key


def key_dir() -> Path:
    """The folder of this core's key, set up on first use: created, seeded from a shipped cache,
    marked as used now, other keys pruned. Falls back to the temporary folder when the base is
    not writable."""
    global _key_dir
    if _key_dir is None:
        for base in (cache_base(), Path(tempfile.gettempdir()) / "opd-numba-cache"):
            try:
                _key_dir = prepare_key_dir(base, key(), PACKAGE_DIR / SHIPPED_DIR_NAME / key())
                break
            except OSError:
                continue
        else:
            raise OSError(f"no writable folder for numba's cache of OPD's kernels (tried {cache_base()})")
    return _key_dir


def prepare_key_dir(base: Path, this_key: str, shipped: Path | None = None,
                    keep_others: int = KEEP_OTHER_KEYS) -> Path:
    """Create ``base/this_key``, copy ``shipped`` into it once, stamp it, prune old keys."""
    folder = base / this_key
    folder.mkdir(parents=True, exist_ok=True)
    if shipped is not None and shipped.is_dir() and not (folder / _SEEDED).exists():
        seed(shipped, folder)
    (folder / _STAMP).touch()
    prune(base, this_key, keep_others)
    return folder


def seed(shipped: Path, folder: Path) -> int:
    """Copy the files of ``shipped`` that ``folder`` lacks (each through a temporary name, so a
    process reading the folder meanwhile never sees half a file); returns how many were copied."""
    copied = 0
    for src in sorted(shipped.rglob("*")):
        if not src.is_file():
            continue
        dest = folder / src.relative_to(shipped)
        if dest.exists():
            continue  # compiled here already (or copied by a process that raced this one)
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.with_name(f".{dest.name}.{os.getpid()}.tmp")
        shutil.copyfile(src, tmp)
        os.replace(tmp, dest)
        copied += 1
    (folder / _SEEDED).write_text(f"{copied} files from {shipped}\n")
    return copied


def prune(base: Path, this_key: str, keep_others: int = KEEP_OTHER_KEYS) -> list[Path]:
    """Delete key folders in ``base`` other than ``this_key`` and the ``keep_others`` most
    recently used; returns the deleted ones. Anything not named like a key is left alone."""
    others = []
    try:
        children = list(base.iterdir())
    except OSError:
        return []
    for child in children:
        if child.name == this_key or not _KEY_NAME.match(child.name) or not child.is_dir():
            continue
        stamp = child / _STAMP
        try:
            used = (stamp if stamp.exists() else child).stat().st_mtime
        except OSError:
            continue
        others.append((used, child))
    others.sort(reverse=True)
    removed = [child for _, child in others[keep_others:]]
    for child in removed:
        shutil.rmtree(child, ignore_errors=True)
    return removed


class _KeyedLocator(_CacheLocator):
    """numba cache locator: ``<key dir>/<the kernel's package>``, stamped by the key.

    The folder is named by the package's import name (``opd_core.solver``, or
    ``bl_ext.user_default.opd.opd_core.solver`` in the extension) because numba's cache files
    name the modules and classes they refer to (each kernel's globals, the named-tuple records
    of its signature) and import them by that name when they are loaded: a cache built under
    one name cannot be loaded under another.
    """

    def __init__(self, py_func: Any, py_file: str) -> None:
        self._lineno = py_func.__code__.co_firstlineno
        self._cache_path = str(key_dir() / py_func.__module__.rpartition(".")[0])

    def get_cache_path(self) -> str:
        return self._cache_path

    def get_source_stamp(self) -> str:
        return key()

    def get_disambiguator(self) -> str:
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func: Any, py_file: str) -> _KeyedLocator | None:
        try:
            Path(py_file).resolve().relative_to(PACKAGE_DIR)
        except ValueError:
            return None  # not a file of this core
        try:
            self = cls(py_func, py_file)
            self.ensure_cache_path()
        except OSError:
            return None
        return self


class _KeyedCacheImpl(CompileResultCacheImpl):
    # numba's own locators after ours: a kernel made with opd_core.jit's decorators in a file
    # outside the core (a test, a tool) is cached as numba caches it
    _locator_classes = [_KeyedLocator, *CompileResultCacheImpl._locator_classes]


class KernelCache(FunctionCache):
    """numba's function cache in the key folder; loads the portable build of a kernel when there
    is none for this machine's CPU (see the module's docstring)."""

    _impl_class = _KeyedCacheImpl

    def _load_overload(self, sig: Any, target_context: Any) -> Any:
        data = super()._load_overload(sig, target_context)
        if data is not None or not self._enabled:
            return data
        index_key = self._index_key(sig, target_context.codegen())
        triple = index_key[1][0]
        portable = (index_key[0], (triple, *PORTABLE_CPU), index_key[2])
        if portable == index_key:
            return None
        data = self._cache_file.load(portable)
        return None if data is None else self._impl.rebuild(target_context, data)


def cached(dispatcher: Any) -> Any:
    """Give a numba dispatcher a :class:`KernelCache` (what ``cache=True`` does with numba's own
    cache: :meth:`numba.core.dispatcher.Dispatcher.enable_caching` sets the same attribute).
    Without numba's JIT (``NUMBA_DISABLE_JIT=1``) the plain function comes back unchanged; when
    no folder is writable the kernel is compiled in every process, with a warning."""
    if not isinstance(dispatcher, Dispatcher):
        return dispatcher
    try:
        dispatcher._cache = KernelCache(dispatcher.py_func)
    except (OSError, RuntimeError) as exc:
        print(f"OPD: numba's cache is off for {dispatcher.py_func.__qualname__}: {exc}", file=sys.stderr)
    _kernels.append(dispatcher)
    return dispatcher


def kernels() -> list[Any]:
    """Every dispatcher :func:`cached` saw in this process."""
    return list(_kernels)


def compile_counts() -> dict[str, Any]:
    """How this process got its kernels so far: ``loaded`` (from the cache), ``compiled``
    (signatures compiled here) and the names of the compiled kernels."""
    loaded = compiled = 0
    names = []
    for d in _kernels:
        stats = d.stats
        loaded += sum(stats.cache_hits.values())
        misses = sum(stats.cache_misses.values())
        compiled += misses
        if misses:
            names.append(f"{d.py_func.__module__}.{d.py_func.__qualname__}")
    return {"loaded": loaded, "compiled": compiled, "compiled_names": sorted(names)}


def holds(sub_package: str) -> bool:
    """Whether this core's key folder holds cached kernels of ``sub_package`` (e.g.
    ``"solver"``), from an earlier run or a shipped cache; a guess for estimates only."""
    folder = key_dir() / f"{__package__}.{sub_package}"
    try:
        return any(folder.glob("*.nbi"))
    except OSError:
        return False

