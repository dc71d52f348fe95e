"""Bounded memory: a 1,000-frame bake needs no more memory than a 100-frame one.

Frames are streamed to disk as they are made, so the memory of this process may not grow with
the frame count. The body has 10k vertices, so holding 1,000 frames in RAM would take 120 MB of
PC2 data alone; its graph is tiny (8 particles, 1 substep) so the solver costs little.

Measured in the test process two ways: the resident set sampled every 10 frames during each bake
(``/proc/self/statm``; immune to a high-water mark left by earlier tests) and the high-water mark
itself (``resource.getrusage``). ``tracemalloc`` is not used: it doubles the run time of the
solver's Python glue and misses leaks in native code, which is what this test caught (numba's
TBB threading layer, see :func:`opd_core.bake._prefer_non_tbb_threading`).
"""

from __future__ import annotations

import resource

import numpy as np

from opd_core.bake import bake
from opd_core.generator import GeneratorSettings
from opd_core.scene import BodySpec, Scene, compose_matrix
from opd_core.solver import Ground, Material, SolverSettings

#: Allowed growth of the process's peak RSS during the 1,000-frame bake, bytes.
RSS_BUDGET = 24 << 20


def dense_sphere(count: int = 10_000, radius: float = 0.1):
    """A convex hull of points on a sphere (about ``count`` vertices)."""
    import trimesh

    rng = np.random.default_rng(0)
    p = rng.normal(size=(count, 3))
    p *= radius / np.linalg.norm(p, axis=1, keepdims=True)
    hull = trimesh.convex.convex_hull(p)
    return np.asarray(hull.vertices, dtype=np.float64), np.asarray(hull.faces, dtype=np.int64)


def current_rss() -> int:
    """Resident set size now, bytes (Linux /proc; the high-water mark elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * resource.getpagesize()
    except OSError:
        return peak_rss()


def peak_rss() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # kB on Linux


def measured_bake(scene, out):
    """Bake; return (result, growth of the resident set seen during the bake)."""
    base = current_rss()
    samples = [base]

    def progress(done, total, elapsed, remaining):
        if done % 10 == 0:
            samples.append(current_rss())

    result = bake(scene, out, checkpoint_every=50, progress=progress)
    samples.append(current_rss())
    return result, max(samples) - base


def test_memory_does_not_grow_with_frames(tmp_path):
    v, f = dense_sphere()
    body = BodySpec("ball", v, f, matrix_world=compose_matrix((0.0, 0.0, 0.5)),
                    material=Material(stiffness=0.3), generator=GeneratorSettings(num_candidate_centers=8))
    scene = Scene(SolverSettings(substeps=1, iterations=1), (body,), ground=Ground(), frame_end=100)

    bake(scene.with_overrides(frames=20), tmp_path / "warm", checkpoint_every=50)  # JIT, imports, first-touch buffers
    _, rss_100 = measured_bake(scene, tmp_path / "short")
    high_100 = peak_rss()
    result, rss_1000 = measured_bake(scene.with_overrides(frames=1000), tmp_path / "long")
    high_1000 = peak_rss()

    assert result.frames_done == 1000
    assert (tmp_path / "long" / "ball.pc2").stat().st_size == 32 + 1000 * v.shape[0] * 12
    # resident memory while baking: 10x the frames, no more than a fixed budget more memory,
    # far below the 120 MB the frames would take (a leak of 7 kB per parallel launch fails this)
    assert rss_1000 < rss_100 + RSS_BUDGET, (rss_100, rss_1000)
    assert high_1000 - high_100 < RSS_BUDGET, (high_100, high_1000)
