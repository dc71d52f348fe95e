"""Generator speed and quality: the bunny at 1500 candidates, and 100k particles.

Usage::

    NUMBA_CACHE_DIR=.cache/numba python bench/bench_generate.py [--repeat 5] [--large 100000]
        [--mesh tests/data/bunny.ply] [--skip-large]

Prints, per case, the median and min wall time of ``--repeat`` timed runs after one warm-up
run (the warm-up pays for the JIT or loads it from the cache), the median CPU time summed over
threads and the load average (wall times on a shared machine depend on it), plus particles, edges, degree range,
components, coverage and outside fraction. The issue's targets: bunny/1500 well under 2 s,
100k particles under 60 s.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from opd_core.generator import GeneratorSettings, generate_graph  # noqa: E402
from opd_core.meshio import load_mesh  # noqa: E402


def run_case(mesh, count: int, repeat: int) -> None:
    settings = GeneratorSettings(num_candidate_centers=count)
    times, cpu = [], []
    graph = None
    for k in range(repeat + 1):
        t0 = time.perf_counter()
        c0 = time.process_time()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            graph = generate_graph(mesh.vertices, mesh.faces, settings)
        if k > 0:  # the first run is the warm-up
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
    s = graph.meta["stats"]
    print(
        f"candidates {count:>7}: median {statistics.median(times):7.3f} s  min {min(times):7.3f} s "
        f"({len(times)} runs; CPU {statistics.median(cpu):.3f} s over all threads; load "
        f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores) | particles {s['particles']} edges {s['edges']} "
        f"degree {s['degree_min']}..{s['degree_max']} (mean {s['degree_mean']:.2f}) "
        f"components {s['components']} coverage {100 * s['coverage']:.1f}% "
        f"outside {100 * s['outside']:.1f}% warnings {len(graph.meta['warnings'])}",
        flush=True,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", default=str(ROOT / "tests" / "data" / "bunny.ply"))
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--large", type=int, default=100_000)
    ap.add_argument("--large-repeat", type=int, default=1)
    ap.add_argument("--skip-large", action="store_true")
    args = ap.parse_args()
    mesh = load_mesh(args.mesh)
    print(f"mesh {args.mesh}: {mesh.vertices.shape[0]} vertices, {mesh.faces.shape[0]} faces")
    run_case(mesh, 1500, args.repeat)
    if not args.skip_large:
        run_case(mesh, args.large, args.large_repeat)


if __name__ == "__main__":
    main()
