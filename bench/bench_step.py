"""Solver throughput and rigidity on the bunny at 1k / 10k / 100k particles (not a test).

    NUMBA_CACHE_DIR=.cache/numba python bench/bench_step.py [--steps 100] [--sizes 1000 10000 100000]
                                                             [--compile] [--soft]

Prints one line per graph: particle-cluster-iterations per second (particles × substeps ×
iterations / s, steady-state median step time), the RMS neighbour-distance change at the end
of the 0.5 m drop (``bench-step``'s scene, dt = 1/300 s, 1 substep, 1 iteration), the lowest
ellipsoid point and the compile/cache-load time. ``--soft`` adds stiffness 0.999 (local clusters
only: what the plain per-cluster algorithm gives for "nearly rigid") and 0.5 without and with
self contacts. ``--compile`` measures cold JIT time in fresh caches for three scenes to show
what leaving stages out saves.

Graphs come from ``opd_core.generator`` (bunny y-up turned z-up), cached in .cache/bench/.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".cache" / "numba"))


def bunny_graph(n: int):
    from opd_core.graph import ParticleGraph

    path = ROOT / ".cache" / "bench" / f"bunny_{n}.npz"
    if path.is_file():
        return ParticleGraph.load(path), "cached"
    import warnings

    from opd_core.generator import GeneratorSettings, generate_graph
    from opd_core.meshio import load_mesh

    mesh = load_mesh(ROOT / "tests" / "data" / "bunny.ply")
    v = mesh.vertices[:, [0, 2, 1]] * [1.0, -1.0, 1.0]  # Stanford y-up → Blender z-up
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        graph = generate_graph(v, mesh.faces, GeneratorSettings(num_candidate_centers=n, seed=0))
    graph.save(path)
    return graph, f"generated in {time.perf_counter() - t0:.1f} s"


COMPILE_SCENES = {
    "rigid, no ground": "rigid",
    "rigid + ground + friction (bench-step)": "rigid_ground",
    "everything (soft+rigid, ground, pairs, self, friction, damping, pins)": "all",
}

COMPILE_SCRIPT = r"""
import sys, json
sys.path.insert(0, {root!r}); sys.path.insert(0, {tests!r})
import numpy as np
import solver_graphs as G
from opd_core.solver import *
kind = {kind!r}
a = G.box(3, 3, 3, 0.1, (0, 0, 0.3)); b = G.box(2, 2, 2, 0.1, (0, 0, 0.8))
if kind == "rigid":
    model = Model.build([a], Material(stiffness=1.0))
elif kind == "rigid_ground":
    model = Model.build([a], Material(stiffness=1.0), ground=Ground())
else:
    model = Model.build([a, b], [Material(stiffness=0.3, damping=0.1), Material(stiffness=1.0)],
                        ground=Ground(), pins={{0: [0]}})
sim = Simulator(model)
print(json.dumps({{"compile_seconds": sim.compile(), "stages": sim.stage_names()}}))
"""


def cold_compile(kind: str) -> dict:
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        code = COMPILE_SCRIPT.format(root=str(ROOT), tests=str(ROOT / "tests"), kind=kind)
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                             check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--sizes", type=int, nargs="*", default=[1000, 10000, 100000])
    ap.add_argument("--soft", action="store_true")
    ap.add_argument("--compile", action="store_true")
    args = ap.parse_args()
    from opd_core.commands.bench_step import run_bench

    rows = []
    for n in args.sizes:
        graph, how = bunny_graph(n)
        print(f"# bunny {n}: {graph.particle_count} particles, {graph.edge_count} edges ({how})",
              flush=True)
        runs = [(1.0, True)]
        if args.soft:
            runs += [(0.999, False), (0.5, False)]
            if n <= 10000:  # self contacts of a soft 100k body take seconds per step (see report)
                runs.append((0.5, True))
        for stiffness, self_collision in runs:
            r = run_bench(graph, steps=args.steps, stiffness=stiffness, self_collision=self_collision)
            rows.append(r)
            print(f"N={r['n_particles']:>6}  stiffness={stiffness:<5}  "
                  f"self={'on ' if self_collision and stiffness < 1 else 'off'}  "
                  f"pci/s={r['pci_per_second'] / 1e6:6.2f} M  step={r['seconds_per_step'] * 1e3:7.2f} ms  "
                  f"rms_nbr_change={100 * r['rms_neighbor_change']:.2e} %  "
                  f"min_support_z={r['min_support_z']:+.4f} m  compile/load={r['compile_seconds']:.2f} s  "
                  f"stages={','.join(r['stages'])}", flush=True)
    if args.compile:
        print("# cold JIT compile time (fresh NUMBA_CACHE_DIR per scene)", flush=True)
        for label, kind in COMPILE_SCENES.items():
            r = cold_compile(kind)
            print(f"{label:<72} {r['compile_seconds']:6.1f} s  stages={','.join(r['stages'])}",
                  flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
