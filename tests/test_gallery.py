"""The seed's experiments (examples/seed/, issue 7): the physically right version of each.

One module-scoped fixture per scene bakes its variants once (``tools.gallery.run_scene``); the
tests only measure. Where the seed showed a defect, the test checks that OPD does not have it.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tools import gallery

ROOT = Path(__file__).resolve().parents[1]


def _runs(name, tmp_path_factory):
    return gallery.run_scene(name, tmp_path_factory.mktemp(f"gallery_{name}"))


@pytest.fixture(scope="module")
def damping_runs(tmp_path_factory):
    return _runs("damping", tmp_path_factory)


@pytest.fixture(scope="module")
def bounce_runs(tmp_path_factory):
    return _runs("bounce", tmp_path_factory)


@pytest.fixture(scope="module")
def stiffness_runs(tmp_path_factory):
    return _runs("stiffness", tmp_path_factory)


@pytest.fixture(scope="module")
def friction_runs(tmp_path_factory):
    return _runs("friction", tmp_path_factory)


@pytest.fixture(scope="module")
def skinning_runs(tmp_path_factory):
    return _runs("skinning", tmp_path_factory)


@pytest.fixture(scope="module")
def timestep_runs(tmp_path_factory):
    return _runs("timestep", tmp_path_factory)


@pytest.fixture(scope="module")
def ducks_runs(tmp_path_factory):
    return _runs("ducks", tmp_path_factory)


@pytest.fixture(scope="module")
def generator_runs(tmp_path_factory):
    return _runs("generator", tmp_path_factory)


# --------------------------------------------------------------------------- damping
def test_damping_removes_wobble_but_not_rigid_motion(damping_runs):
    """Seed: "bodies are stiffer" with damping. OPD's damping (PBD 2007) removes the non-rigid
    velocity only: the jelly's wobble after its impact dies, the spinner's flight is untouched."""
    free, damped = (gallery.measure_damping(damping_runs)[r.label] for r in damping_runs)
    assert free["jelly_impact_frame"] > 0
    # wobble: non-rigid kinetic energy after the impact, integrated over time, and at the end
    assert damped["jelly_nonrigid_ke_after_impact_J_s"] < 0.3 * free["jelly_nonrigid_ke_after_impact_J_s"]
    # (damping 0 still has the goal springs' own damping, ζ₀ = 0.5: its wobble dies too, slower)
    assert damped["jelly_nonrigid_ke_last_quarter_J"] < 0.1 * free["jelly_nonrigid_ke_last_quarter_J"]
    # "stiffer": the damped jelly deforms less on landing
    assert damped["jelly_max_shape_error"] < free["jelly_max_shape_error"]
    # rigid motion: damping takes nothing of the spin, angular momentum or horizontal speed
    assert free["spinner_flight_frames"][1] >= 30
    # (the undamped spinner loses as much or more: its own wobble)
    for key in ("spinner_spin_ratio", "spinner_angular_momentum_ratio"):
        assert damped[key] >= 0.99 * free[key], key
    assert damped["spinner_horizontal_speed_ratio"] == pytest.approx(1.0, abs=0.005)
    assert free["spinner_horizontal_speed_ratio"] == pytest.approx(1.0, abs=0.005)


# --------------------------------------------------------------------------- bounce
def test_bounce_orders_rebounds_without_nan(bounce_runs):
    """Seed: σ = 1000 "bodies are flying after impacts", σ = 0.01 "bounces are reduced".
    OPD's bounce (restitution): rebound heights ordered 1 > 0.5 > 0; nothing is NaN, and a body
    that starts at rest (the seed's 0/0) stays finite and comes to rest."""
    m = gallery.measure_bounce(bounce_runs)
    labels = [r.label for r in bounce_runs]
    first = [m[label]["rebounds"][0] if m[label]["rebounds"] else 0.0 for label in labels]
    assert first[0] > first[1] > first[2], first
    assert first[0] > 0.8                       # restitution 1 "flies": back to most of its height
    assert first[2] < 0.05                      # restitution 0: no real bounce
    for label in labels:
        assert m[label]["finite"], label
    # the resting box stays put: no fly-off (coming fully to rest: the next test)
    for label in labels:
        assert m[label]["resting_max_speed"] < 0.5, label


def test_body_at_rest_comes_to_rest(bounce_runs):
    """A soft box released at rest just above the ground (bounce 0) settles: after 0.75 s no
    particle moves faster than 1 cm/s."""
    m = gallery.measure_bounce(bounce_runs)[bounce_runs[2].label]
    assert m["resting_max_speed_last_half"] < 0.01, m


# --------------------------------------------------------------------------- stiffness
def test_stiffness_soft_deforms_rigid_stays_rigid(stiffness_runs):
    """Seed: stiffness 0.005 "a soft body", 1 "a rigid body". The soft bunny deforms visibly on
    landing; the rigid one keeps its shape within 2 % of its size all the time."""
    m = gallery.measure_stiffness(stiffness_runs)
    assert m["soft"]["max_shape_error"] > 0.02
    assert m["rigid"]["max_shape_error"] < 0.02
    run = stiffness_runs[0]
    assert np.all(np.isfinite(run.x))
    assert gallery.support_height(run, run.body("rigid"))[-1] > -0.05   # landed, not sunk


def test_soft_body_recovers_from_the_landing(stiffness_runs, tmp_path):
    """The soft bunny (stiffness 0.005) recovers from its landing: at the end its shape is the
    one it takes when lowered gently onto the ground, within 10 % (what is left is its sag under
    its own weight, about 10 % of its size at this stiffness: g/(w ω₀² L), see
    solver.settings; the landing leaves nothing of its own)."""
    import dataclasses

    run = stiffness_runs[0]
    k = run.body("soft")
    dropped = gallery.shape_error(run, k)
    assert dropped.max() > 0.02  # it deformed
    body = run.scene.bodies[k]
    lowered = body.matrix_world.copy()
    lowered[2, 3] -= gallery.support_height(run, k)[0] - 0.001  # lowest point 1 mm up
    graph = type(body.graph)(body.graph.x - [0.0, 0.0, body.matrix_world[2, 3] - lowered[2, 3]],
                             body.graph.q, body.graph.radii, body.graph.m, body.graph.nbr_ptr,
                             body.graph.nbr_idx, body.graph.body, body.graph.meta)
    resting = dataclasses.replace(run.scene, bodies=(dataclasses.replace(
        body, matrix_world=lowered, graph=graph),))
    rest = gallery.bake_run(resting, tmp_path / "rest", "lowered")
    sag = gallery.shape_error(rest, 0)[-1]
    assert sag > 0.02
    assert abs(dropped[-1] - sag) < 0.1 * sag, (dropped[-1], sag)


# --------------------------------------------------------------------------- friction
def test_ground_friction_stops_the_loaded_sled_by_coulomb(friction_runs):
    """Ground friction μ = 1 stops the sled (2 m/s) with the rider on it after
    v² / (2 μ g (1 + m_r / m_s)) = 0.16 m (before the contacts between bodies exchanged equal
    and opposite impulses, the rider's landing pressed the sled into the ground and it stopped
    after 0.10 m)."""
    m = gallery.measure_friction(friction_runs)[friction_runs[1].label]
    # the frictionless rider's weight rides on the sled: the ground's friction μ (m_s + m_r) g
    # slows the sled alone, at μ g (1 + m_r / m_s)
    run = friction_runs[1]
    ratio = float(run.mass(run.body("rider")).sum() / run.mass(run.body("sled")).sum())
    assert m["sled_distance_m"] == pytest.approx(2.0**2 / (2 * 9.81 * (1 + ratio)), rel=0.15), m


def test_friction_distances(friction_runs):
    """A sled travels furthest without friction, stops with strong ground friction; with friction
    between the particles only, the rider is carried by the sled instead of sliding over it."""
    m = gallery.measure_friction(friction_runs)
    none, ground, particles = (m[r.label] for r in friction_runs)
    assert none["sled_distance_m"] > 2.5                     # 2 m/s for 1.5 s, no friction
    assert ground["sled_distance_m"] < 0.3 * none["sled_distance_m"]
    assert ground["sled_final_speed"] < 0.01                 # stopped
    assert none["sled_final_speed"] > 1.8
    assert abs(particles["rider_slip_0_3s_m"]) < 0.5 * none["rider_slip_0_3s_m"]
    assert abs(particles["rider_relative_speed_0_3s"]) < 0.05   # carried along: no slip left
    assert particles["sled_distance_m"] > 2.5   # and the sled still glides on the frictionless ground
    # the physically right numbers, Coulomb with μ = 1 (the mean of the two sides). The sled
    # takes the friction the rider feels: their relative speed falls at μ g (1 + m_r / m_s),
    # the rider's 1.5 m/s of slip stops after 1.5² / (2 μ g (1 + m_r / m_s))
    run = friction_runs[2]
    ratio = float(run.mass(run.body("rider")).sum() / run.mass(run.body("sled")).sum())
    assert particles["rider_slip_0_3s_m"] == pytest.approx(1.5**2 / (2 * 9.81 * (1 + ratio)), rel=0.15)


def test_frictionless_rider_keeps_sliding(friction_runs):
    """Without friction nothing acts along the contact: the rider keeps its 1.5 m/s relative
    speed and slips at least 90 % of 1.5 m/s × 0.3 s = 0.45 m. (It slipped 0.34 m, 78 %, while
    the contact normals between the two bodies' particles tilted with their offsets across the
    faces: the bumps of the ellipsoid layers braked it.)"""
    m = gallery.measure_friction(friction_runs)[friction_runs[0].label]
    assert m["rider_slip_0_3s_m"] >= 0.9 * 0.45, m
    assert m["rider_relative_speed_0_3s"] >= 0.95 * 1.5, m


# --------------------------------------------------------------------------- skinning
def test_skinning_rest_frame_is_the_input_mesh(skinning_runs):
    """The mesh recovered from the graph: the skinned Duck at rest equals the input to round-off;
    the per-frame cost is reported (the seed: 1.84 s per frame for 40k vertices)."""
    m = gallery.measure_skinning(skinning_runs)
    assert m["rest_max_error_rel"] < 1e-6                    # PC2 stores float32
    assert 0.0 < m["skin_write_ms_per_frame_median"] < 100.0
    print(f"skinning: {m['vertices']} vertices, {m['skin_write_ms_per_frame_median']:.3f} ms per frame")
    run = skinning_runs[0]
    verts = run.vertices(0)
    assert np.all(np.isfinite(verts))
    # the skinned mesh follows the particles: its centre stays within one particle size of theirs
    size = float(np.cbrt(run.graphs[0].radii.prod(axis=1)).mean())
    drift = np.linalg.norm(verts.mean(axis=1) - run.part(0, run.x).mean(axis=1), axis=1)
    rest = np.linalg.norm(verts[0].mean(0) - run.part(0, run.x)[0].mean(0))
    assert np.all(np.abs(drift - rest) < 2.0 * size)


# --------------------------------------------------------------------------- time step
def test_timestep_no_missed_collisions(timestep_runs):
    """Seed at h = 3e-2: "some collisions are not detected". OPD at the same frame step with its
    substeps: the second box never enters the lander and neither sinks into the ground. (The
    seed's own setting, 1 substep, is baked for the picture: OPD's contacts catch the boxes
    even there, but its error is many times larger.)"""
    m = gallery.measure_timestep(timestep_runs)
    seed, opd, ref = (m[r.label] for r in timestep_runs)
    run = timestep_runs[1]
    min_radius = min(float(g.radii.min()) for g in run.graphs)
    assert opd["dropper_contact_frame"] < run.x.shape[0]     # the boxes do meet
    assert opd["dropper_centres_inside_lander"] == 0
    assert opd["lowest_point_m"] > -0.01 * min_radius
    assert ref["dropper_centres_inside_lander"] == 0
    # the dropper ends on top of the lander: its bottom face on the lander's top
    assert opd["dropper_final_height_m"] == pytest.approx(0.15 + 0.075, abs=0.002)
    assert seed["dropper_centres_inside_lander"] == 0
    assert seed["rms_worst_pct"] > 10 * opd["rms_worst_pct"]


def test_timestep_matches_reference(timestep_runs):
    """At the seed's 3e-2 s frame step, OPD with the scene's substeps (16: what the report
    picks for its default tolerance) matches the 128-substep reference within that tolerance,
    1 % RMS of the bounding-box diagonal at the worst frame."""
    m = gallery.measure_timestep(timestep_runs)
    assert m[timestep_runs[1].label]["rms_worst_pct"] <= 1.0, m


def test_timestep_landing_flat_does_not_slide(timestep_runs):
    """The seed's "sliding artefact": a box landing flat must not drift sideways. Before the
    second box reaches it, the lander's centre moves less than 1 % of its width (3 mm) — at
    every step, the seed's single one included. (With ellipsoids that poked through the
    mesh's faces by different amounts it landed on its lowest bump, tipped, and drifted 6 mm
    at 8 substeps and 11 mm at 64.)"""
    m = gallery.measure_timestep(timestep_runs)
    for run in timestep_runs:
        assert m[run.label]["lander_drift_before_contact_m"] < 0.003, (run.label, m[run.label])


# --------------------------------------------------------------------------- ducks
def test_ducks_never_pass_through(ducks_runs):
    """The seed's demo: three Ducks dropped onto each other land, stack or roll off, and never
    pass through each other or the ground."""
    run = ducks_runs[0]
    m = gallery.measure_ducks(run)
    assert np.all(np.isfinite(run.x))
    assert m["centres_inside_other_duck"] == 0
    # no particle reaches the ground with its centre (depth 1 = centre on the plane)
    assert m["ground_penetration_rel"] < 1.0
    # all three are down: resting on the ground or on another duck (centre below 25 cm)
    for c in m["final_centres"]:
        assert 0.0 < c[2] < 0.25
    # the upper ducks hit the lower ones: their paths cross the lower ducks' columns
    c = np.array(m["final_centres"])
    assert np.min(np.linalg.norm(c[:, None, :2] - c[None, :, :2], axis=2)[np.triu_indices(3, 1)]) > 0.02


# --------------------------------------------------------------------------- generator
def _edge_probes(graph, probes: int = 9) -> np.ndarray:
    rows = np.repeat(np.arange(graph.x.shape[0]), np.diff(graph.nbr_ptr))
    a, b = graph.x[rows], graph.x[graph.nbr_idx]
    t = np.arange(1, probes + 1) / (probes + 1.0)
    return (a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]).reshape(-1, 3)


def _surface_samples(v: np.ndarray, f: np.ndarray, count: int = 200_000) -> np.ndarray:
    """Points spread over the triangles by area (fixed seed), for distances to the surface."""
    rng = np.random.default_rng(0)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    pick = rng.choice(f.shape[0], size=count, p=area / area.sum())
    u, w = rng.random((2, count))
    flip = u + w > 1
    u[flip], w[flip] = 1 - u[flip], 1 - w[flip]
    return a[pick] + u[:, None] * (b - a)[pick] + w[:, None] * (c - a)[pick]


def test_generator_counts_coverage_and_edges(generator_runs):
    """The seed's settings (max_radius, max_distance_neighbors, max_num_neighbors) on the Duck and
    the bunny at the seed's size: the counts follow max_radius, the particles cover the solid,
    edges are capped and short, and no edge crosses empty space."""
    from scipy.spatial import cKDTree

    from opd_core.generator.winding import WindingField

    run = generator_runs[0]
    counts = {}
    for k, body in enumerate(run.scene.bodies):
        g = run.graphs[k]
        st = g.meta["stats"]
        gen = body.generator
        counts[body.name] = st["particles"]
        assert st["coverage_interior"] > 0.85 and st["outside"] < 0.01, body.name
        assert st["components"] == 1, body.name
        deg = np.diff(g.nbr_ptr)
        assert deg.max() <= gen.max_num_neighbors
        rows = np.repeat(np.arange(g.x.shape[0]), deg)
        assert np.linalg.norm(g.x[rows] - g.x[g.nbr_idx], axis=1).max() <= gen.max_distance_neighbors * (1 + 1e-9)
        assert g.radii.max() <= gen.max_radius * (1 + 1e-9)
        # no edge across empty space: every probe point on every edge is inside the mesh or,
        # where an edge cuts a concave corner, within a quarter particle size of the surface
        probes = _edge_probes(g)
        outside = ~WindingField(body.world_vertices(), body.faces).inside(probes)
        surface = cKDTree(_surface_samples(body.world_vertices(), body.faces))
        gap = surface.query(probes[outside])[0]
        spacing = g.meta["resolved"]["spacing"]
        assert outside.mean() < 0.01, (body.name, outside.mean())
        assert gap.size == 0 or gap.max() < 0.25 * spacing, (body.name, gap.max(), spacing)
    for mesh in ("duck", "bunny"):
        a, b, c = counts[f"{mesh}_a"], counts[f"{mesh}_b"], counts[f"{mesh}_c"]
        assert 20 <= a <= 150 and abs(a - b) <= 0.1 * a   # same max_radius: same count (edges
        #                                                     may drop an isolated particle)
        assert c > 5 * a                          # max_radius 0.4: (0.9 / 0.4)³ ≈ 11× as many
        ga, gb = run.graphs[run.body(f"{mesh}_a")], run.graphs[run.body(f"{mesh}_b")]
        assert gb.nbr_idx.size < ga.nbr_idx.size  # shorter max_distance_neighbors, fewer edges


def test_generator_no_entanglement_after_drop(generator_runs):
    """Seed: "a graph with small particles can lead to entanglement". After the drop no two
    particles that are far apart at rest (different limbs) end up inside each other, and every
    body keeps its shape."""
    run = generator_runs[0]
    last = run.x.shape[0] - 1
    from opd_core.quaternion import quat_to_matrix_np
    from scipy.spatial import cKDTree

    for k, name in enumerate(run.names):
        g = run.graphs[k]
        x = run.part(k, run.x)[last]
        rot = quat_to_matrix_np(run.part(k, run.q)[last])
        reach = 2.0 * g.radii.max(axis=1)
        stuck = 0
        for i, j in cKDTree(x).query_pairs(r=float(g.radii.max())):
            rest = np.linalg.norm(g.x[i] - g.x[j])
            if rest < reach[i] + reach[j]:
                continue                         # near at rest: same limb
            local = rot[j].T @ (x[i] - x[j])
            if np.sum((local / g.radii[j]) ** 2) < 1.0:
                stuck += 1
        assert stuck == 0, (name, stuck)
        assert gallery.shape_error(run, k)[last] < 0.05, name


# --------------------------------------------------------------------------- command
def test_gallery_command_renders_a_picture(tmp_path):
    """``python -m tools.gallery -o OUT --only skinning`` (from the repository root) writes the
    picture and gallery.json; an unknown scene is a usage error naming it."""
    out = tmp_path / "g"
    proc = subprocess.run([sys.executable, "-m", "tools.gallery", "-o", str(out), "--only", "skinning"],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    png = out / "skinning.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "gallery.json").is_file()
    bad = subprocess.run([sys.executable, "-m", "tools.gallery", "-o", str(out), "--only", "nope"],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert bad.returncode == 2 and "nope" in bad.stderr



def test_free_spin_is_kept(damping_runs):
    """A freely flying body keeps its spin (angular momentum is conserved in free flight; gravity
    exerts no torque about the centre of mass): within 3 % over 0.65 s, with or without damping."""
    m = gallery.measure_damping(damping_runs)
    for run in damping_runs:
        assert m[run.label]["spinner_angular_momentum_ratio"] == pytest.approx(1.0, abs=0.03), run.label
        assert m[run.label]["spinner_spin_ratio"] == pytest.approx(1.0, abs=0.03), run.label

def test_restitution_one_does_not_gain_energy(bounce_runs):
    """bounce = 1 brings the box back to at most its drop height (frame sampling can only lower
    a measured peak, so any excess is energy the contact added)."""
    m = gallery.measure_bounce(bounce_runs)
    rebounds = m[bounce_runs[0].label]["rebounds"]
    assert rebounds and max(rebounds) <= 1.0, rebounds

def test_restitution_half_rebounds_a_quarter(bounce_runs):
    """Restitution e sends the body back up with e times its impact speed: rebound = e² h."""
    m = gallery.measure_bounce(bounce_runs)
    first = m[bounce_runs[1].label]["rebounds"][0]
    assert first == pytest.approx(0.25, abs=0.08), first

def test_ducks_resting_contacts_resolved(ducks_runs):
    """Ground contact is resolved: during the stacking no particle sinks more than half of its
    depth into the ground, and at rest (last frame) less than a quarter."""
    m = gallery.measure_ducks(ducks_runs[0])
    assert m["ground_penetration_rel"] < 0.5, m
    assert m["final_ground_penetration_rel"] < 0.25, m
