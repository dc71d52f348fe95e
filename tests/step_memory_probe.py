"""Run by tests/test_step_memory.py in a child process (NUMBA_NRT_STATS=1 must be set before numba
is imported): steps two soft bodies on the ground, touching, and prints what they allocated, as
JSON.

``hook_peaks``: the largest transient allocation (bytes, tracemalloc: numpy and numba's runtime
both allocate through it) of each hook of the step (the stages' prepare / project / velocities,
the prediction, load, store, the frame's statistics) over the measured steps. ``growth``: the
traced memory after those steps minus before (gc collected). ``nrt``: numba runtime allocations
and frees during ``steps`` untraced steps, ``rss_growth``: the resident set size after them minus
before (bytes); the hooks are watched (traced) over a fifth as many steps after those.
"""

from __future__ import annotations

import collections
import gc
import json
import os
import sys
import tracemalloc

sys.path.insert(0, os.path.dirname(__file__))

from numba.core.runtime import rtsys  # noqa: E402

import solver_graphs as SG  # noqa: E402
from opd_core.solver import Ground, Material, Model, Simulator, SolverSettings, State  # noqa: E402


#: Steps before anything is measured.
WARM_UP = 500


def rss() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def main(side: int, steps: int) -> dict:
    # two soft blocks side by side on the ground, 2 × side × side / 2 particles each: ground
    # contacts, and pair contacts between the bodies (the search's grid every substep)
    blocks = [SG.graph_from_points(SG.lattice_points(side // 2, side, side, 0.02, (x0, 0.0, 0.05)), 0.01)
              for x0 in (0.0, 0.02 * (side // 2) + 0.001)]
    settings = SolverSettings(substeps=1, iterations=1)
    model = Model.build(blocks, Material(stiffness=0.5, self_collision=False), settings,
                        ground=Ground(0.0))
    sim = Simulator(model, settings)
    state = State.rest(model)
    # JIT, the bodies land and settle, the allocator's arenas and the pages the kernels touch
    # reach their steady size (the resident set grows by ~0.2 MB per 250 steps before that)
    for frame in range(WARM_UP):
        sim.step(state, frame)

    peaks: collections.Counter = collections.Counter()

    def watch(obj, name, label):
        hook = getattr(obj, name)

        def watched(*args, **kwargs):
            before = tracemalloc.get_traced_memory()[0]
            tracemalloc.reset_peak()
            out = hook(*args, **kwargs)
            peaks[label] = max(peaks[label], tracemalloc.get_traced_memory()[1] - before)
            return out

        setattr(obj, name, watched)

    for stage in sim.stages:
        for hook in ("prepare", "project", "velocities"):
            watch(stage, hook, f"{stage.name}.{hook}")
    watch(sim.prediction, "predict", "prediction")
    for hook in ("load", "store", "begin_substep", "update_velocities"):
        watch(sim.work, hook, f"workspace.{hook}")
    watch(sim, "_stats", "frame statistics")

    # untraced: the resident set and numba's runtime over ``steps`` steps
    gc.collect()
    rss0 = rss()
    nrt0 = rtsys.get_allocation_stats()
    for frame in range(WARM_UP, WARM_UP + steps):
        sim.step(state, frame)
    nrt1 = rtsys.get_allocation_stats()
    gc.collect()
    rss1 = rss()
    # traced (slow): each hook's transient peak and what stays behind, over a fifth of them
    tracemalloc.start()
    traced0 = tracemalloc.get_traced_memory()[0]
    for frame in range(WARM_UP + steps, WARM_UP + steps + steps // 5):
        sim.step(state, frame)
    gc.collect()
    traced1 = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    return {
        "particles": model.particle_count,
        "stages": sim.stage_names(),
        "hook_peaks": dict(peaks),
        "growth": traced1 - traced0,
        "nrt": {"alloc": nrt1.alloc - nrt0.alloc, "free": nrt1.free - nrt0.free},
        "rss_growth": rss1 - rss0,
        "array_bytes": model.particle_count * 8,
    }


if __name__ == "__main__":
    print(json.dumps(main(int(sys.argv[1]), int(sys.argv[2]))))
