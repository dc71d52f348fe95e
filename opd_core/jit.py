"""numba options, chosen once for the whole core.

- Every kernel is cached on disk so a new process loads compiled kernels in about a second
  instead of compiling for tens of seconds: in :mod:`opd_core.kernel_cache`'s folder keyed by the
  content of the whole core and its version (numba's own ``cache=True`` notices only edits of the
  kernel's own file). Set ``NUMBA_CACHE_DIR`` before importing numba to move the cache (the
  Blender add-on points it at a per-user folder; the key folders go in ``<it>/opd/``).
- ``FASTMATH`` leaves out ``nnan`` and ``ninf``: full fastmath lets LLVM assume no NaN/Inf and
  compile ``isnan``/``isfinite`` checks away, which would blind the stability guard. It also
  leaves out ``reassoc`` so the order of floating-point sums is the one written in the source:
  results stay bit-identical between the serial and parallel kernels and across thread counts.
  And it leaves out ``contract`` and ``arcp``, whose results depend on what LLVM sees around an
  operation: with ``contract`` a multiply and an add are fused into one rounding or not
  depending on the inlining, which differs between kernels compiled in this process and kernels
  loaded from the cache, so a user's first bake (and a bake resumed from a checkpoint in a new
  process) would differ from a rerun by ~1e-16 m after a few frames (``arcp``'s reciprocals
  depend on the visible uses of a divisor the same way). What that costs in step time is
  measured in CHANGELOG.md (third session).
- ``parallel=True`` only on drivers that own a ``prange``; leaf kernels are serial and
  ``nogil``.

numba freezes module-level globals as constants at compile time: pass tunables as arguments,
never read them from globals inside kernels (the cache key changes with any edit, but a global
changed at run time is not seen by a compiled kernel).

Threading layer: OpenMP with passive waits first, unless the user chose a layer. Measured here
(numba 0.68.1, Debian's libtbb.so.12, 2 shared cores): with TBB every ``parallel=True`` launch
leaks ~7 kB and gets slower the more launches came before (0.8 ms → 3 ms per launch after 40k;
numba issue #10225), so a long bake's memory would grow ~100 kB per frame; libgomp's default
active wait spins and collapses when the cores are shared (0.9–5 frames/s against 26 with
workqueue); with ``OMP_WAIT_POLICY=PASSIVE`` a launch costs 6 µs (workqueue 34 µs) without leaks.
Results are bit-identical on every layer. This must run before the first parallel launch of the process,
which is why it lives here, imported before any kernel is defined.
"""

from __future__ import annotations

import os

import numba

from . import kernel_cache


def _prefer_passive_openmp() -> None:
    if os.environ.get("NUMBA_THREADING_LAYER") or os.environ.get("NUMBA_THREADING_LAYER_PRIORITY"):
        return
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # read when libgomp loads
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]


_prefer_passive_openmp()

FASTMATH = frozenset({"nsz", "afn"})


def _cached_njit(**options):
    """``numba.njit(**options)`` with :mod:`opd_core.kernel_cache`'s cache instead of numba's."""
    jit = numba.njit(**options)

    def decorate(func):
        return kernel_cache.cached(jit(func))

    return decorate


#: Serial leaf kernel.
kernel = _cached_njit(nogil=True, fastmath=set(FASTMATH))

#: Driver that owns a ``numba.prange`` loop.
parallel_kernel = _cached_njit(nogil=True, parallel=True, fastmath=set(FASTMATH))

#: Kernel whose NaN/Inf checks must survive: no fastmath at all.
checked_kernel = _cached_njit(nogil=True)

prange = numba.prange


class Launcher:
    """Calls kernels from fixed call sites straight into their compiled code.

    numba's dispatcher types every argument on every call; for a named tuple
    (:mod:`opd_core.solver.records`) that costs about 1.5 µs, so a 1k-particle substep with a
    few dozen launches spent a fifth of its time there. A stage owns one launcher and calls
    ``self.launch(kernel, *args)``: the first call of each kernel goes through the dispatcher
    (which compiles it or loads it from the cache) and binds the compiled entry point for the
    argument types it got; later calls go to that entry point directly (~0.7 µs).

    The entry point does not check its arguments, so every later call must pass the same types
    as the first (the stages pass their own persistent arrays and records). With
    ``OPD_CHECK_KERNEL_TYPES=1`` in the environment (the test suite sets it) every call checks
    that and raises ``TypeError`` otherwise. Without numba's JIT (``NUMBA_DISABLE_JIT=1``) the
    kernel is called as the Python function it is.
    """

    check_types = os.environ.get("OPD_CHECK_KERNEL_TYPES", "") not in ("", "0")

    def __init__(self) -> None:
        self._entries: dict = {}

    def __call__(self, kernel, *args):
        entry = self._entries.get(kernel)
        if entry is not None:
            if self.check_types:
                self._check(kernel, args)
            return entry(*args)
        result = kernel(*args)
        overloads = getattr(kernel, "overloads", None)
        if overloads is not None:
            signature = tuple(kernel.typeof_pyval(a) for a in args)
            compiled = overloads.get(signature)
            if compiled is not None:
                self._entries[kernel] = compiled.entry_point
                self._entries[(kernel, "signature")] = signature
        return result

    def _check(self, kernel, args) -> None:
        signature = tuple(kernel.typeof_pyval(a) for a in args)
        bound = self._entries[(kernel, "signature")]
        if signature != bound:
            raise TypeError(f"{kernel.__name__}: called with {signature}, bound to {bound}; "
                            f"a call site must keep its argument types")
