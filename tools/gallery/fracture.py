"""The fracture picture (issue 18): ``examples/brittle_slab.toml`` in side views, each piece in
its own colour, the skinned mesh's vertices behind the particles.

    python -m tools.gallery.fracture -o docs/gallery/fracture.png

The scene is stepped here (as :func:`opd_core.bake.bake` steps it) so that every frame's pieces
are known: :attr:`Simulator.model` holds the graphs without their broken edges, whose bodies
are the pieces. The mesh is skinned as the bake skins it (every vertex bound to one piece,
:func:`opd_core.skinning.restrict_to_pieces`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from opd_core.scene import Scene

from .draw import COLORS, _projected_ellipses, _save, _side_view

SCENE = Path(__file__).resolve().parents[2] / "examples" / "brittle_slab.toml"
FRAMES = (0, 5, 7, 10, 14, 35)


def simulate(scene_path: Path = SCENE, frames=FRAMES):
    """Per frame of ``frames`` (0 = rest): (x, q, piece labels (N,), skinned world vertices per
    body); and the prepared scene."""
    from opd_core.bake.prepare import prepare
    from opd_core.skinning import restrict_to_pieces, skin
    from opd_core.solver import Simulator

    prepared = prepare(Scene.load(scene_path))
    sim = Simulator(prepared.model, prepared.scene.solver)
    state = prepared.rest_state()
    offsets = prepared.model.object_offsets
    out = []
    for f in range(max(frames) + 1):
        if f:
            sim.step(state, f)
        if f not in frames:
            continue
        model = sim.model
        verts = []
        for k, graph in enumerate(model.graphs):
            w = prepared.weights[k]
            if graph.body_count > 1:
                w = restrict_to_pieces(w, graph.body)
            a, b = offsets[k], offsets[k + 1]
            verts.append(skin("lbs", w, state.x[a:b], state.q[a:b]))
        out.append((state.x.copy(), state.q.copy(), model.body_of_particle.copy(), verts))
    return prepared, out


def render(path: Path, scene_path: Path = SCENE, frames=FRAMES) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import EllipseCollection
    from matplotlib.patches import Polygon

    prepared, shots = simulate(scene_path, frames)
    radii = np.concatenate([g.radii for g in prepared.graphs])
    ridge = prepared.scene.colliders[0].world_vertices()
    fig, axes = plt.subplots(2, (len(frames) + 1) // 2, figsize=(11.0, 4.6))
    axes = axes.ravel()
    fps = prepared.scene.solver.fps
    for ax, frame, (x, q, piece, verts) in zip(axes, frames, shots):
        ax.add_patch(Polygon(ridge[[0, 1, 2]][:, [0, 2]], closed=True, color="0.75", zorder=0))
        for v in verts:
            ax.plot(v[:, 0], v[:, 2], ",", color="0.35", zorder=1)
        wd, ht, ang = _projected_ellipses(x, q, radii)
        # each object its own pair of colours, one per piece (the first two pieces)
        obj = np.repeat(np.arange(len(prepared.graphs)), np.diff(prepared.model.object_offsets))
        first = np.array([piece[obj == k].min() for k in range(len(prepared.graphs))])
        colours = [COLORS[(2 * k + int(p - first[k])) % len(COLORS)] for k, p in zip(obj, piece)]
        ax.add_collection(EllipseCollection(wd, ht, ang, units="xy", offsets=x[:, [0, 2]],
                                            offset_transform=ax.transData, facecolors=colours,
                                            edgecolors="k", linewidths=0.2, alpha=0.7, zorder=2))
        _side_view(ax, (-0.7, 1.1, -0.02, 0.9))
        ax.set_title(f"{frame / fps:.2f} s: {int(piece.max()) + 1} bodies", fontsize=8)
    return _save(fig, Path(path), "fracture: a brittle slab cracks over a ridge, a rigid stone "
                                  "breaks on landing (one colour per piece)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", default="docs/gallery/fracture.png")
    args = parser.parse_args()
    print(render(Path(args.output)))


if __name__ == "__main__":
    main()
