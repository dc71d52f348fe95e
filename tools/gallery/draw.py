"""The gallery's pictures: side views of the ellipsoids (x to the right, z up) with matplotlib.

One PNG per scene: a strip of frames per variant, plus a plot where it helps (``RENDER`` maps
each scene name to its drawing function). matplotlib is imported inside the drawing functions.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from opd_core.quaternion import quat_to_matrix_np

from .measure import center_of_mass, rigid_velocity, shape_error, support_height
from .scenes import SCENES, Run


def _projected_ellipses(x: np.ndarray, q: np.ndarray, radii: np.ndarray, axes=(0, 2)):
    """Widths, heights (full axes) and angles (degrees) of the ellipsoids' side-view shadows."""
    rot = quat_to_matrix_np(q)
    a = rot[:, list(axes), :] * radii[:, None, :]        # (n, 2, 3): P · R · diag(r)
    cov = a @ a.transpose(0, 2, 1)
    w, v = np.linalg.eigh(cov)
    w = np.sqrt(np.maximum(w, 0.0))
    angle = np.degrees(np.arctan2(v[:, 1, 1], v[:, 0, 1]))
    return 2 * w[:, 1], 2 * w[:, 0], angle


COLORS = ("#d95f02", "#1b9e77", "#7570b3", "#e7298a", "#66a61e", "#e6ab02", "#a6761d")


def draw_particles(ax, run: Run, frame: int, axes=(0, 2), bodies: Sequence[int] | None = None,
                   alpha: float = 0.65) -> None:
    """Side view of the ellipsoids of ``frame`` on a matplotlib axis."""
    from matplotlib.collections import EllipseCollection

    ks = range(len(run.names)) if bodies is None else bodies
    for k in ks:
        x = run.part(k, run.x)[frame]
        wd, ht, ang = _projected_ellipses(x, run.part(k, run.q)[frame], run.graphs[k].radii, axes)
        ec = EllipseCollection(wd, ht, ang, units="xy", offsets=x[:, list(axes)],
                               offset_transform=ax.transData, facecolors=COLORS[k % len(COLORS)],
                               edgecolors="k", linewidths=0.2, alpha=alpha)
        ax.add_collection(ec)


def _side_view(ax, box, ground: bool = True) -> None:
    """What every side view shares: the ground line, the limits ``box`` = (x0, x1, z0, z1), equal
    aspect and no ticks."""
    if ground:
        ax.axhline(0.0, color="0.3", lw=1)
    ax.set_xlim(box[0], box[1])
    ax.set_ylim(box[2], box[3])
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def _strip(fig, gs_row, run: Run, frames: Sequence[int], box, axes=(0, 2), label: str = "",
           bodies=None, ground: bool = True):
    xs = []
    for c, f in enumerate(frames):
        ax = fig.add_subplot(gs_row[c])
        draw_particles(ax, run, f, axes, bodies)
        _side_view(ax, box, ground)
        ax.set_title(f"t = {f / run.fps:.2f} s", fontsize=7)
        if c == 0 and label:
            ax.set_ylabel(label, fontsize=7)
        xs.append(ax)
    return xs


def _bounds(runs: Sequence[Run], axes=(0, 2), pad: float = 0.05, bodies=None) -> tuple[float, float, float, float]:
    pts = []
    for run in runs:
        ks = range(len(run.names)) if bodies is None else bodies
        for k in ks:
            r = float(run.graphs[k].radii.max())
            p = run.part(k, run.x)[..., list(axes)].reshape(-1, 2)
            pts.append(p.min(0) - r)
            pts.append(p.max(0) + r)
    p = np.array(pts)
    lo, hi = p.min(0), p.max(0)
    span = float(max(hi - lo))
    lo, hi = lo - pad * span, hi + pad * span
    lo[1] = min(lo[1], -pad * span)
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


def _figure(rows: int, cols: int, width: float = 11.0, row_height: float = 1.9, plot: bool = True):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.gridspec import GridSpec

    fig = plt.figure(figsize=(width, row_height * rows + 0.5), dpi=80)
    ratios = [1.0] * cols + ([2.2] if plot else [])
    grid = GridSpec(rows, cols + (1 if plot else 0), figure=fig, width_ratios=ratios,
                    wspace=0.08, hspace=0.35)
    return fig, grid


def _save(fig, path: Path, title: str) -> Path:
    import matplotlib.pyplot as plt

    fig.suptitle(title, fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80, bbox_inches="tight")
    plt.close(fig)
    try:  # smaller files: palette PNG when Pillow is there
        from PIL import Image

        Image.open(path).convert("RGB").quantize(colors=128).save(path, optimize=True)
    except ImportError:
        pass
    return path


def _pick_frames(run: Run, n: int = 5) -> list[int]:
    return [int(round(i)) for i in np.linspace(0, run.x.shape[0] - 1, n)]


def draw_variants(runs: Sequence[Run], path: Path, title: str, plot: Callable | None = None,
                  frames: Sequence[int] | None = None, bodies=None, ylabel: str = "") -> Path:
    frames = list(frames) if frames is not None else _pick_frames(runs[0])
    fig, grid = _figure(len(runs), len(frames), plot=plot is not None)
    box = _bounds(runs, bodies=bodies)
    for i, run in enumerate(runs):
        _strip(fig, [grid[i, c] for c in range(len(frames))], run, frames, box, label=run.label,
               bodies=bodies)
    if plot is not None:
        ax = fig.add_subplot(grid[:, len(frames)])
        plot(ax)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    return _save(fig, path, title)


def _plot_lines(ax, runs: Sequence[Run], series: Callable[[Run], tuple[np.ndarray, np.ndarray]],
                ylabel: str) -> None:
    for i, run in enumerate(runs):
        t, y = series(run)
        ax.plot(t, y, color=COLORS[i % len(COLORS)], lw=1.2, label=run.label)
    ax.set_xlabel("time (s)", fontsize=8)
    ax.set_ylabel(ylabel, fontsize=8)
    ax.legend(fontsize=7)


# --------------------------------------------------------------------------- per-scene render
def render_damping(runs, path):
    def plot(ax):
        def nonrigid(run):
            ke = rigid_velocity(run, run.body("jelly"))[3]
            return run.times[1:-1], ke
        _plot_lines(ax, runs, nonrigid, "jelly: non-rigid kinetic energy (J)")
    return draw_variants(runs, path, SCENES["damping"].title, plot)


def render_bounce(runs, path):
    def plot(ax):
        _plot_lines(ax, runs, lambda run: (run.times, support_height(run, run.body("dropped"))),
                    "dropped box: lowest point (m)")
    return draw_variants(runs, path, SCENES["bounce"].title, plot)


def render_stiffness(runs, path):
    run = runs[0]

    def plot(ax):
        for i, name in enumerate(("soft", "rigid")):
            ax.plot(run.times, 100 * shape_error(run, run.body(name)), color=COLORS[i], label=name)
        ax.set_xlabel("time (s)", fontsize=8)
        ax.set_ylabel("shape error (% of size)", fontsize=8)
        ax.legend(fontsize=7)
    frames = [0, 6, 8, 10, 14, run.x.shape[0] - 1]
    return draw_variants(runs, path, SCENES["stiffness"].title, plot, frames=frames)


def render_friction(runs, path):
    def plot(ax):
        for i, run in enumerate(runs):
            cs = center_of_mass(run, run.body("sled"))
            cr = center_of_mass(run, run.body("rider"))
            ax.plot(run.times, cs[:, 0] - cs[0, 0], color=COLORS[i], label=f"sled, {run.label}")
            ax.plot(run.times, cr[:, 0] - cr[0, 0], color=COLORS[i], ls="--", label="rider")
        ax.set_xlabel("time (s)", fontsize=8)
        ax.set_ylabel("distance travelled (m)", fontsize=8)
        ax.legend(fontsize=6)
    return draw_variants(runs, path, SCENES["friction"].title, plot)


def render_timestep(runs, path):
    def plot(ax):
        _plot_lines(ax, runs, lambda run: (run.times, center_of_mass(run, run.body("dropper"))[:, 2]),
                    "dropper: centre height (m)")
    return draw_variants(runs, path, SCENES["timestep"].title, plot)


def render_single(runs, path, name: str, axes=(0, 2)):
    run = runs[0]
    fig, grid = _figure(1, 5, plot=False, row_height=2.6)
    _strip(fig, [grid[0, c] for c in range(5)], run, _pick_frames(run), _bounds(runs, axes), axes)
    return _save(fig, path, SCENES[name].title)


def render_generator(runs, path):
    """Rest graphs (particles and edges) of each body, then the frames after the drop."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    run = runs[0]
    n = len(run.names)
    fig, axs = plt.subplots(2, n, figsize=(2.0 * n, 4.6), dpi=80)
    last = run.x.shape[0] - 1
    for k in range(n):
        g = run.graphs[k]
        for row, f in enumerate((0, last)):
            ax = axs[row, k]
            draw_particles(ax, run, f, (0, 2), [k], alpha=0.5)
            if f == 0:
                rows = np.repeat(np.arange(g.x.shape[0]), np.diff(g.nbr_ptr))
                seg = np.stack([g.x[rows][:, [0, 2]], g.x[g.nbr_idx][:, [0, 2]]], axis=1)
                ax.add_collection(LineCollection(seg, colors="k", linewidths=0.3))
                st = g.meta["stats"]
                ax.set_title(f"{run.names[k]}: {st['particles']} p, {st['edges']} e\n"
                             f"coverage {st['coverage']:.2f} ({st.get('coverage_interior', st['coverage']):.2f} inside)",
                             fontsize=7)
            else:
                ax.set_title(f"t = {f / run.fps:.1f} s", fontsize=7)
            xk = run.part(k, run.x)[..., 0]
            _side_view(ax, (xk.min() - 1.0, xk.max() + 1.0, -0.3, 5.0))
    return _save(fig, path, SCENES["generator"].title)


def render_skinning(runs, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    run = runs[0]
    verts = run.vertices(0)
    faces = run.scene.bodies[0].faces
    frames = _pick_frames(run, 4)
    fig, axs = plt.subplots(2, len(frames), figsize=(2.4 * len(frames), 4.4), dpi=80)
    box = _bounds(runs)
    for c, f in enumerate(frames):
        for row in range(2):
            ax = axs[row, c]
            if row == 0:
                draw_particles(ax, run, f)
                ax.set_title(f"particles, t = {f / run.fps:.2f} s", fontsize=7)
            else:
                tri3 = verts[f][faces]                                    # (F, 3, 3)
                order = np.argsort(tri3[:, :, 1].mean(1))[::-1]           # far faces first
                tri3 = tri3[order]
                normal = np.cross(tri3[:, 1] - tri3[:, 0], tri3[:, 2] - tri3[:, 0])
                facing = np.abs(normal[:, 1]) / (np.linalg.norm(normal, axis=1) + 1e-30)
                shade = 0.45 + 0.5 * facing                              # lit from the viewer
                ax.add_collection(PolyCollection(tri3[:, :, [0, 2]], edgecolors="none",
                                                 facecolors=np.c_[shade, shade * 0.85, shade * 0.2]))
                ax.set_title("skinned mesh", fontsize=7)
            _side_view(ax, box)
    return _save(fig, path, SCENES["skinning"].title)


def render_presets(runs, path, frames: Sequence[int] | None = None):
    """The seven preset balls side by side, one row per frame (before the landing, the landing,
    the squash, after, the end), each ball labelled with its preset; at the right the shape
    error over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.gridspec import GridSpec

    from .measure import first_contact_frame

    run = runs[0]
    last = run.x.shape[0] - 1
    if frames is None:
        land = min(first_contact_frame(run, k, 0.02 * float(support_height(run, k)[0]))
                   for k in range(len(run.names)))
        frames = sorted({0, land, min(land + 1, last), min(land + 4, last), last})
    box = _bounds(runs, pad=0.02)
    aspect = (box[3] - box[2]) / (box[1] - box[0])
    width = 8.0
    fig = plt.figure(figsize=(width + 3.6, 0.95 * width * aspect * len(frames) + 0.6), dpi=80)
    grid = GridSpec(len(frames), 2, figure=fig, width_ratios=[width, 3.0], wspace=0.12, hspace=0.25)
    for r, f in enumerate(frames):
        ax = fig.add_subplot(grid[r, 0])
        draw_particles(ax, run, f)
        _side_view(ax, box)
        ax.set_ylabel(f"t = {f / run.fps:.2f} s", fontsize=8)
        for k, name in enumerate(run.names):
            if r == 0:
                c = center_of_mass(run, k)[0]
                ax.text(c[0], box[3], name, ha="center", va="top", fontsize=9, color=COLORS[k % len(COLORS)])
    ax = fig.add_subplot(grid[:, 1])
    for k, name in enumerate(run.names):
        ax.plot(run.times, 100 * shape_error(run, k), color=COLORS[k % len(COLORS)], lw=1.2, label=name)
    ax.set_xlabel("time (s)", fontsize=8)
    ax.set_ylabel("shape error (% of size)", fontsize=8)
    ax.legend(fontsize=7)
    ax.tick_params(labelsize=7)
    ax.grid(alpha=0.3)
    return _save(fig, path, SCENES["presets"].title)


RENDER = {
    "damping": render_damping, "bounce": render_bounce, "stiffness": render_stiffness,
    "friction": render_friction, "timestep": render_timestep, "skinning": render_skinning,
    "generator": render_generator,
    "ducks": lambda runs, path: render_single(runs, path, "ducks"),
    "presets": render_presets,
}
