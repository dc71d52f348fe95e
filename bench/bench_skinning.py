"""Skinning benchmark: V vertices × F frames (default 100k × 250), LBS and DQS.

    NUMBA_CACHE_DIR=.cache/numba python bench/bench_skinning.py [--vertices 100000] [--frames 250]

Prints the one-off weight computation time and the per-frame kernel time (JIT excluded: one
warm-up frame first). Particles: a jittered lattice inside the vertex cloud, ~1 per 60 vertices
(the bunny's ratio with the default generator settings is of that order).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import opd_core.bake  # noqa: E402,F401  (threading layer: OpenMP over TBB, as in a bake)
from opd_core.quaternion import axis_angle_to_quat_np, quat_multiply_np  # noqa: E402
from opd_core.skinning import SkinningWeights, skin  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vertices", type=int, default=100_000)
    ap.add_argument("--frames", type=int, default=250)
    ap.add_argument("--particles", type=int, default=1500)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    verts = rng.uniform(-1, 1, size=(args.vertices, 3))
    n = args.particles
    side = int(round(n ** (1 / 3)))
    grid = np.array(list(np.ndindex(side, side, side)), dtype=np.float64)
    spacing = 2.0 / side
    px = -1 + (grid + 0.5) * spacing + rng.uniform(-0.1, 0.1, grid.shape) * spacing
    n = px.shape[0]
    pq = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    radii = np.full((n, 3), 0.6 * spacing)
    t = time.perf_counter()
    weights = SkinningWeights.compute(verts, px, pq, radii, body=np.zeros(n, dtype=np.int64))
    t_weights = time.perf_counter() - t

    frames_x = [px + rng.normal(scale=0.01, size=px.shape) for _ in range(4)]
    frames_q = [quat_multiply_np(np.array([axis_angle_to_quat_np(a, 0.3) for a in rng.normal(size=(n, 3))]), pq)
                for _ in range(4)]
    out = np.empty((args.vertices, 3))
    print(f"{args.vertices} vertices, {n} particles, {args.frames} frames; weights {t_weights:.2f} s")
    for method in ("lbs", "dqs"):
        skin(method, weights, frames_x[0], frames_q[0], out=out)  # JIT / cache load
        t = time.perf_counter()
        for f in range(args.frames):
            skin(method, weights, frames_x[f % 4], frames_q[f % 4], out=out)
        dt = time.perf_counter() - t
        print(f"{method}: {dt:.2f} s for {args.frames} frames ({dt / args.frames * 1e3:.2f} ms/frame)")


if __name__ == "__main__":
    main()
