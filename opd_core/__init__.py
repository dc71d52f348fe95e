"""OPD core: oriented-particle soft and rigid bodies (Müller & Chentanez 2011), Blender-free.

Nothing in this package imports ``bpy``, ``bmesh`` or ``mathutils``; ``tests/test_no_blender_imports.py``
walks the sources to prove it. Heavy modules (numba kernels) are imported where they are used, so
``import opd_core`` stays fast.
"""

from __future__ import annotations

__version__ = "0.1.0"

from .errors import BakeCancelled, FileFormatError, InputError, OPDError, StabilityError
from .graph import ParticleGraph

__all__ = [
    "__version__",
    "OPDError",
    "InputError",
    "FileFormatError",
    "StabilityError",
    "BakeCancelled",
    "ParticleGraph",
]
