"""The temporary folders bakes run in, and cleaning up after a Blender that crashed mid-bake.

Every bake writes into its own ``opd_bake_*`` folder in the system's temporary directory and
removes it when it is applied or cancelled. A Blender that crashes (or is killed) mid-bake cannot,
so :func:`clean_stale` removes such folders at the next bake, but only folders that are certainly
OPD's and certainly abandoned:

- a folder made by :func:`make` holds :data:`OWNER_FILE`, which the baking process keeps locked
  (``fcntl.flock`` / ``msvcrt.locking``) for as long as it runs; the operating system drops the
  lock when the process dies, so an unlocked owner file means no running bake owns the folder,
  whichever process or Blender made it;
- an older folder without an owner file is removed only when everything in it is a file a bake
  writes and nothing was written to it for :data:`ABANDONED_AFTER_S` (a running bake writes every
  frame).

No ``bpy`` here; tested without Blender (tests/test_addon_workdirs.py).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import IO, Any

PREFIX = "opd_bake_"
OWNER_FILE = "opd-owner.lock"
#: Files and folders a bake's folder may hold (the core's outputs and work folder).
BAKE_NAMES = {".opd_bake", "bake.json", "particles.npz"}
BAKE_SUFFIXES = (".pc2", ".npz", ".json", ".part", ".f64", ".jsonl", ".tmp")
ABANDONED_AFTER_S = 24 * 3600.0

try:  # POSIX
    import fcntl

    def _try_lock(f: IO[Any]) -> bool:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return False
        return True

    def _unlock(f: IO[Any]) -> None:
        fcntl.flock(f.fileno(), fcntl.LOCK_UN)
except ImportError:  # Windows
    import msvcrt

    def _try_lock(f: IO[Any]) -> bool:
        try:
            f.seek(0)
            msvcrt.locking(f.fileno(), msvcrt.LK_NBLCK, 1)  # type: ignore[attr-defined]
        except OSError:
            return False
        return True

    def _unlock(f: IO[Any]) -> None:
        f.seek(0)
        msvcrt.locking(f.fileno(), msvcrt.LK_UNLCK, 1)  # type: ignore[attr-defined]


class WorkDir:
    """A bake's temporary folder, owned (locked) until :meth:`remove`."""

    def __init__(self, parent: str | os.PathLike[str] | None = None) -> None:
        self.path = Path(tempfile.mkdtemp(prefix=PREFIX, dir=parent))
        self._owner: IO[Any] | None = open(self.path / OWNER_FILE, "a+")
        if not _try_lock(self._owner):  # a fresh folder: nobody else can hold it
            raise OSError(f"cannot lock {self.path / OWNER_FILE}")
        self._owner.write(f"pid {os.getpid()}\n")
        self._owner.flush()

    def remove(self) -> None:
        if self._owner is not None:
            try:
                _unlock(self._owner)
            finally:
                self._owner.close()
                self._owner = None
        shutil.rmtree(self.path, ignore_errors=True)


def make(parent: str | os.PathLike[str] | None = None) -> WorkDir:
    return WorkDir(parent)


def _abandoned(folder: Path) -> bool:
    owner = folder / OWNER_FILE
    if owner.is_file():
        try:
            with open(owner, "a+") as f:
                if not _try_lock(f):
                    return False  # a running bake holds it
                _unlock(f)
                return True
        except OSError:
            return False
    # made before owner files existed: only a folder of bake files nobody wrote to for a day
    newest = 0.0
    for root, dirs, files in os.walk(folder):
        here = Path(root)
        for name in dirs + files:
            if here == folder and name not in BAKE_NAMES and not name.endswith(BAKE_SUFFIXES):
                return False
            try:
                newest = max(newest, (here / name).stat().st_mtime)
            except OSError:
                return False
    return time.time() - newest > ABANDONED_AFTER_S


def clean_stale(parent: str | os.PathLike[str] | None = None) -> list[Path]:
    """Remove abandoned ``opd_bake_*`` folders in ``parent`` (the temp directory); returns them."""
    base = Path(parent) if parent is not None else Path(tempfile.gettempdir())
    removed: list[Path] = []
    try:
        candidates = [p for p in base.iterdir() if p.name.startswith(PREFIX) and p.is_dir() and not p.is_symlink()]
    except OSError:
        return removed
    for folder in candidates:
        if _abandoned(folder):
            shutil.rmtree(folder, ignore_errors=True)
            if not folder.exists():
                removed.append(folder)
    return removed
