"""OPD core: oriented-particle soft and rigid bodies (Müller & Chentanez 2011), Blender-free.

Nothing in this package imports ``bpy``, ``bmesh`` or ``mathutils``; ``tests/test_no_blender_imports.py``
walks the sources to prove it. Heavy modules (numba kernels) are imported where they are used, so
``import opd_core`` stays fast, and needs no numpy: the Blender add-on imports :mod:`.defaults`
(when it is enabled) and :mod:`.errors` (to report a missing numpy) before it has unpacked its
bundled numpy (Debian's Blender 3.4 has none). :class:`ParticleGraph` is imported on first access.
"""

from __future__ import annotations

__version__ = "0.1.0"

from typing import Any

from .errors import BakeCancelled, FileFormatError, InputError, OPDError, StabilityError

__all__ = [
    "__version__",
    "OPDError",
    "InputError",
    "FileFormatError",
    "StabilityError",
    "BakeCancelled",
    "ParticleGraph",
]


def __getattr__(name: str) -> Any:
    """``opd_core.ParticleGraph`` on first access (PEP 562): :mod:`.graph` needs numpy."""
    if name == "ParticleGraph":
        from .graph import ParticleGraph

        return ParticleGraph
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
