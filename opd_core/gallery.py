"""The seed's experiments as a gallery: bake each scene of ``examples/seed/`` and draw it.

Each :class:`GalleryScene` names a scene file and the variants the seed compared (damping on and
off, three bounce values, three friction set-ups, ...). :func:`run_scene` bakes every variant
with :func:`opd_core.bake.bake` (the graphs are generated once per scene, so all variants simulate
the same particles) and returns :class:`Run` objects; the ``measure_*`` functions turn runs into
the numbers the README quotes and ``tests/test_gallery.py`` checks; :func:`render` draws one PNG
per scene with matplotlib (a strip of side views of the particles, plus a plot where useful).

Pure core: no Blender. matplotlib is imported inside the drawing functions only.

Example::

    from opd_core.gallery import render_gallery
    render_gallery("out/gallery", only=["bounce"])      # out/gallery/bounce.png, gallery.json
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from .errors import InputError

#: Folder of the bundled seed scenes.
SCENE_DIR = Path(__file__).resolve().parent.parent / "examples" / "seed"


# --------------------------------------------------------------------------- scenes and variants
@dataclass(frozen=True)
class Variant:
    """One version of a scene: material fields for every body (or per body), ground, solver."""

    label: str
    material: dict[str, Any] = field(default_factory=dict)
    body_material: dict[str, dict[str, Any]] = field(default_factory=dict)
    ground: dict[str, Any] = field(default_factory=dict)
    solver: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class GalleryScene:
    name: str
    title: str
    variants: tuple[Variant, ...] = (Variant("OPD"),)

    @property
    def path(self) -> Path:
        return SCENE_DIR / f"{self.name}.toml"


SCENES: dict[str, GalleryScene] = {s.name: s for s in (
    GalleryScene("damping", "PBD 2007 damping: wobble removed, rigid motion kept", (
        Variant("damping 0", material={"damping": 0.0}),
        Variant("damping 0.5", material={"damping": 0.5}),
    )),
    GalleryScene("generator", "generator at the seed's settings, dropped"),
    GalleryScene("stiffness", "stiffness 0.005 (left) and 1 (right)"),
    GalleryScene("bounce", "bounce (the seed's σ) 1, 0.5, 0", (
        Variant("bounce 1 (σ = 1000)", material={"bounce": 1.0}, ground={"bounce": 1.0}),
        Variant("bounce 0.5", material={"bounce": 0.5}, ground={"bounce": 0.5}),
        Variant("bounce 0 (σ = 0.01)", material={"bounce": 0.0}, ground={"bounce": 0.0}),
    )),
    GalleryScene("friction", "sled and rider: friction off, ground only, particles only", (
        Variant("no friction"),
        Variant("ground friction only", ground={"static_friction": 2.0, "dynamic_friction": 2.0}),
        Variant("particle friction only",
                body_material={"rider": {"static_friction": 2.0, "dynamic_friction": 2.0}}),
    )),
    GalleryScene("skinning", "the skinned Duck"),
    GalleryScene("timestep", "frame step 3e-2 s: the seed's 1 substep, OPD's 16, reference 128", (
        Variant("1 substep (the seed)", solver={"substeps": 1}),
        Variant("16 substeps (scene)"),
        Variant("128 substeps (reference)", solver={"substeps": 128}),
    )),
    GalleryScene("ducks", "three Ducks dropped onto each other"),
)}


def get_scene(name: str) -> GalleryScene:
    try:
        return SCENES[name]
    except KeyError:
        raise InputError(f"gallery scene {name!r} does not exist; choose from {', '.join(SCENES)}") from None


def load_scene(name: str):
    """The scene file of ``name`` with its particle graphs generated (shared by the variants)."""
    from .generator import generate_graph
    from .scene import Scene
    import warnings

    scene = Scene.load(get_scene(name).path)
    bodies = []
    for body in scene.bodies:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            graph = generate_graph(body.world_vertices(), body.faces, body.generator)
        bodies.append(dataclasses.replace(body, graph=graph))
    return dataclasses.replace(scene, bodies=tuple(bodies))


def apply_variant(scene, variant: Variant):
    """``scene`` with ``variant``'s overrides (validated by the dataclasses)."""
    bodies = []
    for body in scene.bodies:
        fields = {**variant.material, **variant.body_material.get(body.name, {})}
        bodies.append(dataclasses.replace(body, material=dataclasses.replace(body.material, **fields))
                      if fields else body)
    changes: dict[str, Any] = {"bodies": tuple(bodies)}
    if variant.ground:
        changes["ground"] = dataclasses.replace(scene.ground, **variant.ground)
    if variant.solver:
        changes["solver"] = dataclasses.replace(scene.solver, **variant.solver)
    return dataclasses.replace(scene, **changes)


# --------------------------------------------------------------------------- runs
@dataclass
class Run:
    """One baked variant: particle frames and what is needed to measure them.

    ``x`` (F, N, 3) and ``q`` (F, N, 4) are the particle frames (frame 0 = rest), ``offsets``
    (K+1,) the particle range of each body, ``names`` the body names, ``graphs`` the world-space
    graphs, ``fps`` the frame rate, ``out_dir`` the bake folder (PC2 files, bake.json).
    """

    label: str
    scene: Any
    x: np.ndarray
    q: np.ndarray
    offsets: np.ndarray
    names: list[str]
    graphs: list[Any]
    fps: float
    out_dir: Path
    bake_json: dict[str, Any]

    def body(self, name: str) -> int:
        return self.names.index(name)

    def part(self, k: int, arr: np.ndarray) -> np.ndarray:
        return arr[:, self.offsets[k]:self.offsets[k + 1]]

    def mass(self, k: int) -> np.ndarray:
        return self.graphs[k].m

    @property
    def times(self) -> np.ndarray:
        return np.arange(self.x.shape[0]) / self.fps

    def vertices(self, k: int) -> np.ndarray:
        """(F, V, 3) skinned vertices of body k in world space (from its PC2 file)."""
        from .pc2 import read_pc2
        from .scene import transform_points

        pc2 = read_pc2(self.out_dir / self.bake_json["outputs"]["pc2"][self.names[k]])
        body = self.scene.bodies[k]
        return np.stack([transform_points(body.matrix_world, f) for f in np.asarray(pc2.positions)])


def bake_run(scene, out_dir: str | os.PathLike[str], label: str = "OPD") -> Run:
    """Bake ``scene`` (graphs already set) into ``out_dir`` and load the frames."""
    from .bake import bake, load_particles

    result = bake(scene, out_dir, checkpoint_every=0)
    if result.guard is not None:
        raise result.guard
    p = load_particles(result.particles_npz)
    info = json.loads(Path(result.bake_json).read_text())
    return Run(label=label, scene=scene, x=p["x"], q=p["q"], offsets=p["object_offsets"],
               names=[str(n) for n in p["names"]], graphs=[b.graph for b in scene.bodies],
               fps=float(scene.solver.fps), out_dir=Path(out_dir), bake_json=info)


def run_scene(name: str, out_dir: str | os.PathLike[str]) -> list[Run]:
    """Bake every variant of gallery scene ``name`` into ``out_dir/<variant index>``."""
    gs = get_scene(name)
    scene = load_scene(name)
    return [bake_run(apply_variant(scene, v), Path(out_dir) / f"v{i}", v.label)
            for i, v in enumerate(gs.variants)]


# --------------------------------------------------------------------------- measurements
def center_of_mass(run: Run, k: int) -> np.ndarray:
    """(F, 3) mass-weighted centre of body k."""
    m = run.mass(k)
    return np.einsum("n,fnd->fd", m, run.part(k, run.x)) / m.sum()


def shape_error(run: Run, k: int) -> np.ndarray:
    """(F,) RMS distance of body k's particles from the best rigid fit of its rest shape,
    as a fraction of the rest bounding-box diagonal (Kabsch, mass-weighted)."""
    m = run.mass(k)
    rest = run.graphs[k].x
    rc = rest - (m @ rest) / m.sum()
    diag = float(np.linalg.norm(rest.max(0) - rest.min(0)))
    out = np.empty(run.x.shape[0])
    for f, xf in enumerate(run.part(k, run.x)):
        xc = xf - (m @ xf) / m.sum()
        u, _, vt = np.linalg.svd((xc * m[:, None]).T @ rc)
        d = np.sign(np.linalg.det(u @ vt))
        r = u @ np.diag([1.0, 1.0, d]) @ vt
        res = xc - rc @ r.T
        out[f] = np.sqrt((m * (res * res).sum(1)).sum() / m.sum()) / diag
    return out


def rigid_velocity(run: Run, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Central-difference velocities of body k split into rigid and non-rigid parts.

    Returns ``(v_com (F-2, 3), omega (F-2, 3), angular momentum about the centre (F-2, 3),
    non-rigid kinetic energy (F-2,))``; entry j belongs to frame j + 1.
    """
    m = run.mass(k)
    x = run.part(k, run.x)
    v = (x[2:] - x[:-2]) * (run.fps / 2.0)
    xm = x[1:-1]
    c = np.einsum("n,fnd->fd", m, xm) / m.sum()
    vc = np.einsum("n,fnd->fd", m, v) / m.sum()
    r = xm - c[:, None]
    u = v - vc[:, None]
    ang = np.einsum("n,fnd->fd", m, np.cross(r, u))
    rr = np.einsum("n,fn->f", m, (r * r).sum(2))
    inertia = rr[:, None, None] * np.eye(3) - np.einsum("n,fni,fnj->fij", m, r, r)
    omega = np.linalg.solve(inertia, ang[..., None])[..., 0]
    nonrigid = u - np.cross(omega[:, None], r)
    ke = 0.5 * np.einsum("n,fn->f", m, (nonrigid * nonrigid).sum(2))
    return vc, omega, ang, ke


def ground_penetration(run: Run, k: int, frames: Sequence[int] | None = None) -> float:
    """Deepest ground penetration of body k's ellipsoids over all frames, as a fraction of each
    particle's own extent below its centre (1 = the centre reaches the ground)."""
    from .quaternion import quat_to_matrix_np

    radii = run.graphs[k].radii
    worst = 0.0
    for f in (range(run.x.shape[0]) if frames is None else frames):
        ez = quat_to_matrix_np(run.part(k, run.q)[f])[:, 2, :] * radii
        sup = np.linalg.norm(ez, axis=1)
        pen = sup - run.part(k, run.x)[f, :, 2]
        worst = max(worst, float(np.max(pen / sup)))
    return worst


def support_height(run: Run, k: int) -> np.ndarray:
    """(F,) lowest point of body k's ellipsoids above the ground plane z = 0."""
    from .quaternion import quat_to_matrix_np

    radii = run.graphs[k].radii
    low = np.empty(run.x.shape[0])
    for f in range(run.x.shape[0]):
        rot = quat_to_matrix_np(run.part(k, run.q)[f])              # (n, 3, 3)
        ez = rot[:, 2, :] * radii                                    # z-row of R·diag(r)
        low[f] = np.min(run.part(k, run.x)[f, :, 2] - np.linalg.norm(ez, axis=1))
    return low


def centres_inside(run: Run, a: int, b: int, f: int, scale: float = 1.0) -> int:
    """Particles of body a whose centre lies inside an ellipsoid of body b (× ``scale``)."""
    from scipy.spatial import cKDTree

    from .quaternion import quat_to_matrix_np

    xa = run.part(a, run.x)[f]
    xb = run.part(b, run.x)[f]
    rb = run.graphs[b].radii * scale
    rot = quat_to_matrix_np(run.part(b, run.q)[f])
    hits = cKDTree(xb).query_ball_point(xa, r=float(rb.max()))
    count = 0
    for i, near in enumerate(hits):
        for j in near:
            local = rot[j].T @ (xa[i] - xb[j])
            if np.sum((local / rb[j]) ** 2) < 1.0:
                count += 1
                break
    return count


def first_contact_frame(run: Run, k: int, tol: float) -> int:
    low = support_height(run, k)
    hit = np.flatnonzero(low < tol)
    return int(hit[0]) if hit.size else -1


def measure_damping(runs: Sequence[Run]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for run in runs:
        j = run.body("jelly")
        s = run.body("spinner")
        _, _, _, ke = rigid_velocity(run, j)
        impact = first_contact_frame(run, j, 0.01)
        after = ke[impact:]
        vc, omega, ang, _ = rigid_velocity(run, s)
        airborne = support_height(run, s)[1:-1] > 0.05
        f1 = int(np.argmin(airborne)) - 2 if not airborne.all() else len(airborne) - 1
        f0 = 0
        out[run.label] = {
            "jelly_impact_frame": impact,
            "jelly_nonrigid_ke_after_impact_J_s": float(after.sum() / run.fps),
            "jelly_nonrigid_ke_last_quarter_J": float(ke[-len(ke) // 4:].mean()),
            "jelly_max_shape_error": float(shape_error(run, j)[impact:].max()),
            "spinner_flight_frames": [f0 + 1, f1 + 1],
            "spinner_spin_ratio": float(np.linalg.norm(omega[f1]) / np.linalg.norm(omega[f0])),
            "spinner_angular_momentum_ratio": float(np.linalg.norm(ang[f1]) / np.linalg.norm(ang[f0])),
            "spinner_horizontal_speed_ratio": float(np.linalg.norm(vc[f1, :2]) / np.linalg.norm(vc[f0, :2])),
        }
    return out


def rebound_heights(run: Run, k: int, drop_height: float) -> list[float]:
    """Peaks of body k's lowest point after each impact, as fractions of ``drop_height``."""
    low = support_height(run, k)
    peaks = [float(low[i]) for i in range(1, len(low) - 1) if low[i] >= low[i - 1] and low[i] > low[i + 1]]
    return [p / drop_height for p in peaks if p > 1e-3 * drop_height]


def measure_bounce(runs: Sequence[Run]) -> dict[str, Any]:
    out = {}
    for run in runs:
        k = run.body("dropped")
        r = run.body("resting")
        drop = float(support_height(run, k)[0])
        vr = np.linalg.norm(np.diff(run.part(r, run.x), axis=0), axis=2) * run.fps
        out[run.label] = {
            "drop_height_m": drop,
            "rebounds": rebound_heights(run, k, drop),
            "finite": bool(np.all(np.isfinite(run.x)) and np.all(np.isfinite(run.q))),
            "resting_max_speed_last_half": float(vr[len(vr) // 2:].max()),
            "resting_max_speed": float(vr.max()),
        }
    return out


def measure_stiffness(runs: Sequence[Run]) -> dict[str, Any]:
    run = runs[0]
    out = {}
    for name in ("soft", "rigid"):
        k = run.body(name)
        err = shape_error(run, k)
        out[name] = {"max_shape_error": float(err.max()), "peak_frame": int(err.argmax()),
                     "final_shape_error": float(err[-1]),
                     "final_mean_last_quarter": float(err[-len(err) // 4:].mean())}
    return out


def measure_friction(runs: Sequence[Run]) -> dict[str, Any]:
    out = {}
    for run in runs:
        s, r = run.body("sled"), run.body("rider")
        cs, cr = center_of_mass(run, s), center_of_mass(run, r)
        vs = np.diff(cs, axis=0) * run.fps
        rel = (cr[:, 0] - cs[:, 0]) - (cr[0, 0] - cs[0, 0])
        t = int(round(0.3 * run.fps))
        out[run.label] = {
            "sled_distance_m": float(cs[-1, 0] - cs[0, 0]),
            "sled_final_speed": float(np.linalg.norm(vs[-1])),
            "rider_slip_0_3s_m": float(rel[t]),
            "rider_relative_speed_0_3s": float((rel[t + 1] - rel[t - 1]) * run.fps / 2),
        }
    return out


def measure_ducks(run: Run) -> dict[str, Any]:
    k_all = range(len(run.names))
    ground = min(float(support_height(run, k).min()) for k in k_all)
    inside = 0
    for f in range(run.x.shape[0]):
        for a in k_all:
            for b in k_all:
                if a != b:
                    inside += centres_inside(run, a, b, f)
    final = [center_of_mass(run, k)[-1].tolist() for k in k_all]
    pen = max(ground_penetration(run, k) for k in k_all)
    last = max(ground_penetration(run, k, [run.x.shape[0] - 1]) for k in k_all)
    return {"lowest_point_m": ground, "ground_penetration_rel": pen, "final_ground_penetration_rel": last,
            "centres_inside_other_duck": inside, "final_centres": final,
            "min_radius_m": float(min(g.radii.min() for g in run.graphs))}


# --------------------------------------------------------------------------- drawing
def _projected_ellipses(x: np.ndarray, q: np.ndarray, radii: np.ndarray, axes=(0, 2)):
    """Widths, heights (full axes) and angles (degrees) of the ellipsoids' side-view shadows."""
    from .quaternion import quat_to_matrix_np

    rot = quat_to_matrix_np(q)
    a = rot[:, list(axes), :] * radii[:, None, :]        # (n, 2, 3): P · R · diag(r)
    cov = a @ a.transpose(0, 2, 1)
    w, v = np.linalg.eigh(cov)
    w = np.sqrt(np.maximum(w, 0.0))
    angle = np.degrees(np.arctan2(v[:, 1, 1], v[:, 0, 1]))
    return 2 * w[:, 1], 2 * w[:, 0], angle


COLORS = ("#d95f02", "#1b9e77", "#7570b3", "#e7298a", "#66a61e", "#e6ab02")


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


def _strip(fig, gs_row, run: Run, frames: Sequence[int], box, axes=(0, 2), label: str = "",
           bodies=None, ground: bool = True):
    xs = []
    for c, f in enumerate(frames):
        ax = fig.add_subplot(gs_row[c])
        draw_particles(ax, run, f, axes, bodies)
        if ground:
            ax.axhline(0.0, color="0.3", lw=1)
        ax.set_xlim(box[0], box[1])
        ax.set_ylim(box[2], box[3])
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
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
            ax.axhline(0.0, color="0.3", lw=1)
            xk = run.part(k, run.x)[..., 0]
            ax.set_xlim(xk.min() - 1.0, xk.max() + 1.0)
            ax.set_ylim(-0.3, 5.0)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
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
            ax.axhline(0.0, color="0.3", lw=1)
            ax.set_xlim(box[0], box[1])
            ax.set_ylim(box[2], box[3])
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
    return _save(fig, path, SCENES["skinning"].title)


def measure_skinning(runs: Sequence[Run]) -> dict[str, Any]:
    run = runs[0]
    from .pc2 import read_pc2

    body = run.scene.bodies[0]
    pc2 = read_pc2(run.out_dir / run.bake_json["outputs"]["pc2"][body.name])
    first = np.asarray(pc2.positions[0], dtype=np.float64)
    size = float(np.linalg.norm(body.vertices.max(0) - body.vertices.min(0)))
    per = [f["skin_write_s"] for f in run.bake_json["frames"]]
    return {
        "vertices": int(body.vertices.shape[0]),
        "particles": int(run.x.shape[1]),
        "rest_max_error_rel": float(np.abs(first - body.vertices).max() / size),
        "skin_write_ms_per_frame_median": 1000.0 * float(np.median(per)),
    }


def measure_generator(runs: Sequence[Run]) -> dict[str, Any]:
    run = runs[0]
    out = {}
    err = {k: shape_error(run, k) for k in range(len(run.names))}
    for k, name in enumerate(run.names):
        st = run.graphs[k].meta["stats"]
        out[name] = {"particles": st["particles"], "edges": st["edges"], "coverage": st["coverage"],
                     "coverage_interior": st.get("coverage_interior", st["coverage"]),
                     "outside": st["outside"], "components": st["components"],
                     "final_shape_error": float(err[k][-1]), "max_shape_error": float(err[k].max())}
    return out


def top_height(run: Run, k: int) -> np.ndarray:
    """(F,) highest point of body k's ellipsoids."""
    from .quaternion import quat_to_matrix_np

    radii = run.graphs[k].radii
    out = np.empty(run.x.shape[0])
    for f in range(run.x.shape[0]):
        ez = quat_to_matrix_np(run.part(k, run.q)[f])[:, 2, :] * radii
        out[f] = np.max(run.part(k, run.x)[f, :, 2] + np.linalg.norm(ez, axis=1))
    return out


def dropper_contact_frame(run: Run) -> int:
    """First frame at which the dropper's lowest point reaches the lander's top."""
    gap = support_height(run, run.body("dropper")) - top_height(run, run.body("lander"))
    hit = np.flatnonzero(gap <= 0.0)
    return int(hit[0]) if hit.size else run.x.shape[0]


def measure_timestep(runs: Sequence[Run]) -> dict[str, Any]:
    """Each run against the last (the reference): worst-frame RMS skinned-vertex error in % of
    each body's rest diagonal, the lander's sideways drift and the dropper's clearance."""
    ref = runs[-1]
    out = {}
    for run in runs:
        row: dict[str, Any] = {}
        worst = 0.0
        for k in range(len(run.names)):
            v, vr = run.vertices(k), ref.vertices(k)
            rest = run.scene.bodies[k].world_vertices()
            diag = float(np.linalg.norm(rest.max(0) - rest.min(0)))
            rms = np.sqrt(np.mean(np.sum((v - vr) ** 2, axis=2), axis=1)) / diag * 100.0
            worst = max(worst, float(rms.max()))
        lander, dropper = run.body("lander"), run.body("dropper")
        c = center_of_mass(run, lander)
        hit = dropper_contact_frame(run)
        row["rms_worst_pct"] = worst
        row["dropper_contact_frame"] = hit
        row["lander_drift_before_contact_m"] = float(np.linalg.norm(c[:hit, :2] - c[0, :2], axis=1).max())
        row["dropper_centres_inside_lander"] = int(sum(centres_inside(run, dropper, lander, f)
                                                      for f in range(run.x.shape[0])))
        row["dropper_final_height_m"] = float(center_of_mass(run, dropper)[-1, 2])
        row["lowest_point_m"] = float(min(support_height(run, k).min() for k in range(len(run.names))))
        out[run.label] = row
    return out


MEASURE = {
    "damping": measure_damping, "bounce": measure_bounce, "stiffness": measure_stiffness,
    "friction": measure_friction, "ducks": lambda runs: measure_ducks(runs[0]),
    "skinning": measure_skinning, "generator": measure_generator, "timestep": measure_timestep,
}
RENDER = {
    "damping": render_damping, "bounce": render_bounce, "stiffness": render_stiffness,
    "friction": render_friction, "timestep": render_timestep, "skinning": render_skinning,
    "generator": render_generator,
    "ducks": lambda runs, path: render_single(runs, path, "ducks"),
}


def render(name: str, out_dir: str | os.PathLike[str], picture_dir: str | os.PathLike[str] | None = None,
           report: bool = True) -> dict[str, Any]:
    """Bake, measure and draw gallery scene ``name``; returns the numbers and the picture path.

    The bakes go to ``out_dir/<name>/``; the picture to ``picture_dir/<name>.png`` (default
    ``out_dir``). For ``timestep`` with ``report``, the error-against-run-time report of the
    scene is written to ``out_dir/timestep/report`` and its plot copied next to the picture.
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    pictures = Path(picture_dir) if picture_dir is not None else out
    runs = run_scene(name, out / name)
    numbers = MEASURE[name](runs)
    png = RENDER[name](runs, pictures / f"{name}.png")
    result: dict[str, Any] = {"scene": name, "picture": str(png), "numbers": numbers}
    if name == "timestep" and report:
        from .report import ReportSettings, run_report

        rep = run_report(load_scene(name), out / name / "report",
                         ReportSettings(max_substeps=32, max_iterations=2, repeats=1, workers=1))
        dest = pictures / "timestep_report.png"
        dest.write_bytes(Path(rep.paths["png"]).read_bytes())
        result["report"] = {"recommendation": rep.recommendation, "converged": rep.converged,
                            "reference": rep.reference["label"],
                            "rows": [{k: r[k] for k in ("label", "seconds", "rms_worst_pct")} for r in rep.rows],
                            "picture": str(dest)}
    result["seconds"] = time.perf_counter() - t0
    return result


def render_gallery(out_dir: str | os.PathLike[str], only: Sequence[str] | None = None,
                   picture_dir: str | os.PathLike[str] | None = None,
                   log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Render every scene (or ``only`` these) and write ``out_dir/gallery.json``."""
    names = list(only) if only else list(SCENES)
    for n in names:
        get_scene(n)
    results = {}
    for n in names:
        if log:
            log(f"{n}: baking {len(SCENES[n].variants)} variant(s)")
        results[n] = render(n, out_dir, picture_dir)
        if log:
            log(f"{n}: {results[n]['picture']} in {results[n]['seconds']:.1f} s")
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    (Path(out_dir) / "gallery.json").write_text(json.dumps(results, indent=2, default=float))
    return results
