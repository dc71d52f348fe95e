"""numba options, chosen once for the whole core.

- ``cache=True`` everywhere so a new process loads compiled kernels in about a second instead
  of compiling for tens of seconds. Set ``NUMBA_CACHE_DIR`` before importing numba to move the
  cache (the Blender add-on points it at a per-user folder).
- ``FASTMATH`` leaves out ``nnan`` and ``ninf``: full fastmath lets LLVM assume no NaN/Inf and
  compile ``isnan``/``isfinite`` checks away, which would blind the stability guard. It also
  leaves out ``reassoc`` so the order of floating-point sums is the one written in the source:
  results stay bit-identical between the serial and parallel kernels and across thread counts.
- ``parallel=True`` only on drivers that own a ``prange``; leaf kernels are serial and
  ``nogil``.

numba's cache freezes module-level globals as constants and does not notice edits in other
modules: pass tunables as arguments, never read them from globals inside kernels.
"""

from __future__ import annotations

import numba

FASTMATH = frozenset({"nsz", "arcp", "contract", "afn"})

#: Serial leaf kernel.
kernel = numba.njit(cache=True, nogil=True, fastmath=set(FASTMATH))

#: Driver that owns a ``numba.prange`` loop.
parallel_kernel = numba.njit(cache=True, nogil=True, parallel=True, fastmath=set(FASTMATH))

#: Kernel whose NaN/Inf checks must survive: no fastmath at all.
checked_kernel = numba.njit(cache=True, nogil=True)

prange = numba.prange
