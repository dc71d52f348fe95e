"""The gallery's measurements: the numbers ``examples/seed/README.md`` quotes and
``tests/test_gallery.py`` checks, computed from baked :class:`~.scenes.Run` objects.

Lengths in metres, times in seconds; shape errors as fractions of a body's rest bounding-box
diagonal. ``MEASURE`` maps each scene name to the function that measures its runs.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from opd_core.pc2 import read_pc2
from opd_core.quaternion import quat_to_matrix_np

from .scenes import Run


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


def measure_skinning(runs: Sequence[Run]) -> dict[str, Any]:
    run = runs[0]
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


def measure_presets(runs: Sequence[Run]) -> dict[str, Any]:
    """Per preset ball (examples/presets.toml): its drop, the first rebound of its lowest point
    (fraction of the drop), the largest and the final shape error (fraction of its size) and the
    frame it first touches the ground."""
    run = runs[0]
    out: dict[str, Any] = {}
    for k, name in enumerate(run.names):
        low = support_height(run, k)
        drop = float(low[0])
        rebounds = rebound_heights(run, k, drop)
        err = shape_error(run, k)
        out[name] = {"drop_m": drop, "first_rebound": rebounds[0] if rebounds else 0.0,
                     "landing_frame": first_contact_frame(run, k, 0.02 * drop),
                     "max_shape_error": float(err.max()), "final_shape_error": float(err[-1]),
                     "finite": bool(np.all(np.isfinite(run.part(k, run.x))))}
    return out


MEASURE = {
    "damping": measure_damping, "bounce": measure_bounce, "stiffness": measure_stiffness,
    "friction": measure_friction, "ducks": lambda runs: measure_ducks(runs[0]),
    "skinning": measure_skinning, "generator": measure_generator, "timestep": measure_timestep,
    "presets": measure_presets,
}
