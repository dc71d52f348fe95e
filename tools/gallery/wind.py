"""The force-field example (``examples/wind.toml``, issue 18) baked and drawn for the gallery.

Run from the repository root::

    python -m tools.gallery.wind -o out/gallery [--pictures docs/gallery]

A strip of side views (x right, z up) with the wind's direction and the sink's reach drawn in,
and a plot of each body's horizontal speed against the terminal speed its wind drag predicts
(strength / drag). Kept apart from :mod:`.scenes` (the seed's experiments of
``examples/seed/``) because the scene lives in ``examples/``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import warnings
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .draw import COLORS, _bounds, _figure, _pick_frames, _save, _side_view, draw_particles
from .measure import center_of_mass
from .scenes import Run, bake_run

SCENE = Path(__file__).resolve().parents[2] / "examples" / "wind.toml"
TITLE = "wind (strength 12 m/s², drag 4/s, gusts) and a point force pulling within 0.6 m of its point"


def load_wind(path: Path = SCENE):
    """The example with its particle graphs generated."""
    from opd_core.generator import generate_graph
    from opd_core.scene import Scene

    scene = Scene.load(path)
    bodies = []
    for body in scene.bodies:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            graph = generate_graph(body.world_vertices(), body.faces, body.generator)
        bodies.append(dataclasses.replace(body, graph=graph))
    return dataclasses.replace(scene, bodies=tuple(bodies))


def measure_wind(run: Run) -> dict[str, Any]:
    """Each body's centre at the end and its largest horizontal speed; the wind's terminal speed."""
    wind = next(f for f in run.scene.forces if f.kind == "wind")
    out: dict[str, Any] = {"terminal_speed": wind.strength / wind.drag}
    for k, name in enumerate(run.names):
        c = center_of_mass(run, k)
        vx = np.diff(c[:, 0]) * run.fps
        out[name] = {"end": c[-1].round(3).tolist(), "max_vx": float(vx.max())}
    return out


def render_wind(run: Run, path: Path, frames: Sequence[int] | None = None) -> Path:
    from matplotlib.patches import Circle

    frames = list(frames) if frames is not None else _pick_frames(run)
    fig, grid = _figure(1, len(frames), width=14.0, row_height=2.6)
    box = _bounds([run])
    wind = next(f for f in run.scene.forces if f.kind == "wind")
    sinks = [f for f in run.scene.forces if f.kind == "point"]
    for c, f in enumerate(frames):
        ax = fig.add_subplot(grid[0, c])
        draw_particles(ax, run, f)
        _side_view(ax, box)
        ax.set_title(f"t = {f / run.fps:.2f} s", fontsize=7)
        x0, z0 = box[0] + 0.05 * (box[1] - box[0]), box[3] - 0.08 * (box[3] - box[2])
        ax.annotate("", xy=(x0 + 0.4 * wind.direction[0], z0 + 0.4 * wind.direction[2]),
                    xytext=(x0, z0), arrowprops=dict(arrowstyle="->", color="0.35"))
        for s in sinks:
            ax.add_patch(Circle((s.location[0], s.location[2]), s.max_distance, fill=False,
                                ls="--", lw=0.6, color="0.4"))
            ax.plot([s.location[0]], [s.location[2]], "x", color="0.3", ms=4)
    ax = fig.add_subplot(grid[0, len(frames)])
    for k, name in enumerate(run.names):
        c = center_of_mass(run, k)
        ax.plot(run.times[1:], np.diff(c[:, 0]) * run.fps, color=COLORS[k % len(COLORS)], lw=1.2,
                label=name)
    ax.axhline(wind.strength / wind.drag, color="k", ls=":", lw=1,
               label="strength / drag (free air)")
    ax.set_xlabel("time (s)", fontsize=8)
    ax.set_ylabel("horizontal speed (m/s)", fontsize=8)
    ax.legend(fontsize=6)
    ax.tick_params(labelsize=7)
    ax.grid(alpha=0.3)
    return _save(fig, path, TITLE)


def render(out_dir: str | Path, picture_dir: str | Path | None = None) -> dict[str, Any]:
    """Bake the example into ``out_dir/wind``, draw ``picture_dir/wind.png``; the numbers."""
    out = Path(out_dir)
    run = bake_run(load_wind(), out / "wind", "OPD")
    png = render_wind(run, Path(picture_dir or out) / "wind.png")
    return {"scene": "wind", "picture": str(png), "numbers": measure_wind(run)}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.gallery.wind", description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--out", required=True, help="folder for the bake")
    parser.add_argument("--pictures", help="folder for wind.png (default: --out)")
    args = parser.parse_args(argv)
    print(json.dumps(render(args.out, args.pictures), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
