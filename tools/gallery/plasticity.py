"""The plasticity example (``examples/clay_drop.toml``): bake it, measure it, draw it.

    python -m tools.gallery.plasticity -o out/clay_drop [--picture docs/gallery/plasticity.png]

An elastic ball and a clay ball (``plastic_yield`` 0.02) thrown onto the ground: the picture is
a strip of side views of their particles and a plot of each mesh's height (from the baked PC2
files, relative to its rest height) over time. Kept apart from the seed's gallery
(:mod:`.scenes`), whose scenes are the seed project's experiments.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import warnings
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .draw import COLORS, draw_variants
from .scenes import Run, bake_run

SCENE = Path(__file__).resolve().parents[2] / "examples" / "clay_drop.toml"


def load_clay_scene():
    """The example scene with its graphs generated."""
    from opd_core.generator import generate_graph
    from opd_core.scene import Scene

    scene = Scene.load(SCENE)
    bodies = []
    for body in scene.bodies:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            graph = generate_graph(body.world_vertices(), body.faces, body.generator)
        bodies.append(dataclasses.replace(body, graph=graph))
    return dataclasses.replace(scene, bodies=tuple(bodies))


def mesh_heights(run: Run, k: int) -> np.ndarray:
    """(F,) height of body k's baked mesh over its height at rest."""
    z = run.vertices(k)[:, :, 2]
    return np.ptp(z, axis=1) / np.ptp(run.scene.bodies[k].world_vertices()[:, 2])


def measure_plasticity(run: Run) -> dict[str, Any]:
    """Each ball's lowest and final mesh height (fractions of its rest height)."""
    out: dict[str, Any] = {}
    for k, name in enumerate(run.names):
        h = mesh_heights(run, k)
        out[name] = {"lowest_height": float(h.min()), "final_height": float(h[-1]),
                     "final_height_spread_last_quarter": float(np.ptp(h[3 * len(h) // 4:]))}
    return out


def render_plasticity(run: Run, path: Path) -> Path:
    def plot(ax):
        for k, name in enumerate(run.names):
            ax.plot(run.times, mesh_heights(run, k), color=COLORS[k], lw=1.2, label=name)
        ax.set_xlabel("time (s)", fontsize=7)
        ax.set_ylabel("mesh height / rest height", fontsize=7)
        ax.legend(fontsize=7)

    frames = [0, 1, 2, 5, run.x.shape[0] - 1]  # before, at and after the impact, the end
    return draw_variants([run], path, "plasticity: elastic (left) and clay (plastic_yield 0.02, "
                         "right) thrown onto the ground", plot=plot, frames=frames)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.gallery.plasticity",
                                description="bake and draw examples/clay_drop.toml")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR")
    p.add_argument("--picture", default=None, metavar="PNG",
                   help="where to write the picture (default OUTDIR/plasticity.png)")
    args = p.parse_args(argv)
    run = bake_run(load_clay_scene(), Path(args.output) / "bake", "clay_drop")
    png = render_plasticity(run, Path(args.picture or Path(args.output) / "plasticity.png"))
    print(json.dumps({"picture": str(png), "numbers": measure_plasticity(run)}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
