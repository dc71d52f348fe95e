"""Invariants and closed-form checks of the solver (small graphs, shared compiled kernels)."""

from __future__ import annotations

import numpy as np
import pytest

import solver_graphs as G
from opd_core.errors import InputError, StabilityError
from solver_graphs import moved
from opd_core.quaternion import quat_conjugate_np, quat_multiply_np
from opd_core.solver import Ground, Material, Model, Pin, SolverSettings, State, Simulator

RIGID = Material(stiffness=1.0)


def run(model, state, frames, settings=None):
    sim = Simulator(model, settings or model.settings)
    stats = [sim.step(state, f) for f in range(frames)]
    return stats


def mass_of(model):
    return model.to_input_order(model.m_s)


# ---------------------------------------------------------------- settings
def test_settings_validate_with_clear_messages():
    with pytest.raises(InputError, match="stiffness"):
        Material(stiffness=1.5)
    with pytest.raises(InputError, match="substeps"):
        SolverSettings(substeps=0)
    with pytest.raises(InputError, match="normal"):
        Ground(normal=(0.0, 0.0, 0.0))
    g = Ground(normal=(0.0, 0.0, 2.0))
    assert g.normal == (0.0, 0.0, 1.0)


# ---------------------------------------------------------------- kinematics
@pytest.mark.parametrize("stiffness", [1.0, 0.3])
def test_free_fall_matches_closed_form(stiffness):
    graph = G.jittered(G.box(2, 2, 2, 0.1), seed=3)
    s = SolverSettings(fps=24.0, substeps=8)
    model = Model.build([graph], Material(stiffness=stiffness, damping=0.2), s)
    v0 = np.array([[0.5, -0.2, 3.0]])
    state = State.rest(model, velocity=v0)
    x0 = state.x.copy()
    frames = 12
    run(model, state, frames, s)
    t = frames / s.fps
    h = s.substep_time
    g = np.asarray(s.gravity)
    exact = x0 + v0 * t + 0.5 * g * t * t
    # symplectic Euler: x_n = x0 + v0 t + g h² n(n+1)/2 = exact + ½ g h t
    assert np.abs(state.x - (exact + 0.5 * g * h * t)).max() < 1e-9
    assert np.abs(state.x - exact).max() <= 0.5 * np.linalg.norm(g) * h * t + 1e-9
    assert np.abs(state.v - (v0 + g * t)).max() < 1e-9


@pytest.mark.parametrize("stiffness", [1.0, 0.2])
def test_momentum_conserved_without_gravity_and_ground(stiffness):
    graph = G.jittered(G.box(3, 3, 2, 0.1), seed=4)
    s = SolverSettings(gravity=(0.0, 0.0, 0.0), substeps=4, iterations=2)
    model = Model.build([graph], Material(stiffness=stiffness, damping=0.3, self_collision=False), s)
    rng = np.random.default_rng(0)
    state = State.rest(model, velocity=[[0.3, 0.1, -0.2]], angular_velocity=[[1.0, -2.0, 0.5]])
    state.v += rng.normal(size=state.v.shape) * 0.2  # internal (non-rigid) motion too
    m = mass_of(model)[:, None]
    p0 = (m * state.v).sum(0)
    run(model, state, 10, s)
    p1 = (m * state.v).sum(0)
    assert np.abs(p1 - p0).max() < 1e-10 * max(1.0, np.abs(p0).max())


@pytest.mark.parametrize("lower, upper", [(1.0, 1.0), (0.8, 1.0), (1.0, 0.8), (0.8, 0.5)])
def test_colliding_bodies_conserve_momentum(lower, upper):
    """A box thrown off-centre onto another (no gravity, no ground): the contact between the
    bodies exchanges equal and opposite impulses, so the total momentum stays what it was to
    round-off (before, each rigid body solved its own side against the other's velocity and a
    rigid box dropped on another, or on a soft one, gained 30 % of its momentum sideways; two
    soft ones lost 3 % to their per-particle averages). For
    two rigid bodies the angular momentum is kept to 1 %: the impulses conserve it exactly, the
    free flight turns a body at constant ω (no gyroscopic term), which keeps it only for a spin
    about a principal axis."""
    a = G.jittered(G.box(4, 4, 2, 0.1), seed=7)
    b = moved(G.jittered(G.box(3, 3, 3, 0.1), seed=8), (0.04, -0.03, 0.27))
    s = SolverSettings(gravity=(0.0, 0.0, 0.0), substeps=16)
    mats = [Material(stiffness=lower, damping=0.1), Material(stiffness=upper, bounce=0.2)]
    model = Model.build([a, b], mats, s)
    state = State.rest(model, velocity=[[0.0, 0.0, 0.0], [0.2, 0.0, -2.0]],
                       angular_velocity=[[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    m = mass_of(model)[:, None]
    p0 = (m * state.v).sum(0)
    sim = Simulator(model, s)

    def angular_momentum():
        # the particles' orbits and their ellipsoids' spins, I_i = m/5 (tr M − M)
        radii = model.to_input_order(model.radii_s)
        from opd_core.quaternion import quat_to_matrix_np

        rot = quat_to_matrix_np(state.q)
        shape = np.einsum("nij,nj,nkj->nik", rot, radii ** 2, rot)
        inertia = m[:, :, None] / 5.0 * (np.trace(shape, axis1=1, axis2=2)[:, None, None] * np.eye(3) - shape)
        return (m * np.cross(state.x, state.v)).sum(0) + np.einsum("nij,nj->i", inertia, state.omega)

    l0 = angular_momentum()
    for f in range(8):
        sim.step(state, f)
        p1 = (m * state.v).sum(0)
        assert np.abs(p1 - p0).max() < 1e-9 * np.abs(p0).max(), (f, p1, p0)
    vz = [state.v[model.to_input_order(model.body_s) == k, 2].mean() for k in (0, 1)]
    assert vz[0] < -0.1  # the lower box was hit
    if lower == upper == 1.0:
        assert np.linalg.norm(angular_momentum() - l0) < 0.01 * np.linalg.norm(l0)


def test_rigid_body_keeps_its_shape_under_any_rotation_and_translation():
    graph = G.jittered(G.box(3, 2, 2, 0.1), seed=5)
    s = SolverSettings(gravity=(0.0, 0.0, 0.0), substeps=6)
    model = Model.build([graph], RIGID, s)
    state = State.rest(model, velocity=[[1.0, -0.5, 0.25]], angular_velocity=[[3.0, 7.0, -5.0]])
    rest = state.x.copy()
    run(model, state, 20, s)
    d0 = np.linalg.norm(rest[:, None] - rest[None], axis=-1)
    d1 = np.linalg.norm(state.x[:, None] - state.x[None], axis=-1)
    assert np.abs(d1 - d0).max() < 1e-10
    # every particle turned by the same rotation
    rel = quat_multiply_np(state.q, quat_conjugate_np(graph.q))
    rel *= np.sign(rel[:, :1])
    assert np.abs(rel - rel[0]).max() < 1e-9
    assert abs(np.linalg.norm(rel[0, 1:])) > 0.1  # it did rotate


def test_soft_body_at_a_rotated_translated_rest_pose_does_not_move():
    graph = G.jittered(G.box(3, 3, 2, 0.1), seed=6)
    turn = G.random_rotations(1, 9)[0]
    placed = moved(graph, (3.0, -2.0, 5.0), turn)
    s = SolverSettings(gravity=(0.0, 0.0, 0.0), substeps=4, iterations=3)
    # the model's rest shape is the original graph; the state starts rigidly moved
    model = Model.build([graph], Material(stiffness=0.1, self_collision=False), s)
    state = State.rest(model)
    state.x[:] = placed.x
    state.q[:] = placed.q
    run(model, state, 5, s)
    assert np.abs(state.x - placed.x).max() < 1e-10
    dq = np.abs(np.abs(np.einsum("ij,ij->i", state.q, placed.q)) - 1.0).max()
    assert dq < 1e-10


@pytest.mark.parametrize("stiffness", [1.0, 0.5])
def test_body_at_rest_on_the_ground_stays_at_rest(stiffness):
    graph = moved(G.box(3, 3, 2, 0.1), (0.0, 0.0, 0.05))  # bottom spheres touch z = 0
    s = SolverSettings()
    model = Model.build([graph], Material(stiffness=stiffness), s, ground=Ground())
    state = State.rest(model)
    x0 = state.x.copy()
    sim = Simulator(model, s)
    for f in range(24):
        sim.step(state, f)
    settled = state.x.copy()
    for f in range(24, 48):
        stats = sim.step(state, f)
    # a rigid body does not move at all; a soft one sags under its weight and then stays
    sag = 2e-3 * 0.1 if stiffness == 1.0 else 1e-3
    assert np.abs(settled - x0).max() < sag
    assert np.abs(state.x - settled).max() < 1e-5
    assert np.abs(state.x[:, :2] - x0[:, :2]).max() < 1e-5  # no creeping sideways
    assert stats.max_speed < 1e-3


def test_results_are_bit_identical_between_runs():
    graph = G.jittered(G.box(3, 3, 3, 0.1, (0, 0, 0.3)), seed=7)
    other = moved(G.box(2, 2, 2, 0.1), (0.05, 0.05, 0.75))
    s = SolverSettings(substeps=4)
    model = Model.build([graph, other], [Material(stiffness=0.2), RIGID], s, ground=Ground())
    out = []
    for _ in range(2):
        state = State.rest(model, velocity=[[0.0, 0.0, 0.0], [0.0, 0.0, -3.0]])
        run(model, state, 8, s)
        out.append(state)
    for name in ("x", "v", "q", "omega"):
        assert np.array_equal(getattr(out[0], name), getattr(out[1], name))


# ---------------------------------------------------------------- contacts
@pytest.mark.parametrize("mu,sticks", [(0.6, True), (0.15, False)])
def test_box_on_a_tilted_ground_sticks_above_tan_angle_and_slides_below(mu, sticks):
    angle = np.radians(20.0)  # tan = 0.364
    normal = np.array([np.sin(angle), 0.0, np.cos(angle)])
    ground = Ground(normal=tuple(normal), static_friction=mu, dynamic_friction=0.8 * mu)
    box = G.box(3, 3, 2, 0.1)
    # rotate the box onto the slope, resting on it
    axis_q = np.array([np.cos(angle / 2), 0.0, np.sin(angle / 2), 0.0])
    rest = moved(box, rotation=axis_q)
    lift = 0.05 - float((rest.x @ normal).min())
    rest = moved(rest, lift * normal)
    mat = Material(stiffness=1.0, static_friction=mu, dynamic_friction=0.8 * mu)
    s = SolverSettings()
    model = Model.build([rest], mat, s, ground=ground)
    state = State.rest(model)
    x0 = state.x.mean(0)
    run(model, state, 24, s)
    slide = float(np.linalg.norm(state.x.mean(0) - x0))
    if sticks:
        assert slide < 2e-3
    else:
        # a = g (sin − μ_k cos) for one second: about 2.2 m/s², 1.1 m
        assert slide > 0.3
    assert float((state.x @ normal).min()) > 0.04  # stays on top of the plane


def test_no_tunnelling_through_the_ground_at_20_m_per_s():
    plate = G.box(4, 4, 1, 0.04, (0.0, 0.0, 0.5))  # 4 cm thin plate
    s = SolverSettings()
    model = Model.build([plate], RIGID, s, ground=Ground())
    state = State.rest(model, velocity=[[0.0, 0.0, -20.0]])
    stats = run(model, state, 6, s)
    assert state.x[:, 2].min() > 0.0
    assert all(st.max_penetration < 0.02 for st in stats)


def test_self_contact_lists_find_what_a_full_scan_finds():
    """The Verlet lists of self contacts (rebuilt only when a particle strays half their skin
    from its body's rigid motion; while a body deforms fast the grid is scanned directly) give
    every substep exactly the candidates that rescanning the hash grid gives: a soft ball
    dropped on the ground and squashed, a second one landing on it."""
    from opd_core.solver import pair_search as PS

    a = moved(G.ball(0.1, 0.03), (0.0, 0.0, 0.15))
    b = moved(G.ball(0.08, 0.03), (0.05, 0.0, 0.4))
    s = SolverSettings(substeps=4)
    model = Model.build([a, b], [Material(stiffness=0.05), Material(stiffness=0.2)], s, ground=Ground())
    sim = Simulator(model, s)
    state = State.rest(model)
    search = next(stage for stage in sim.stages if isinstance(stage, PS.PairSearch))
    table = search.table
    reused, checks, selfs = [0], [0], [0]
    find = search.search

    def candidates():
        return [sorted(zip(table.j[i, :table.count[i]], map(tuple, table.n[i, :table.count[i]])))
                for i in range(model.particle_count)]

    def checked(x, v, shape, h):
        lost = find(x, v, shape, h)
        reused[0] += search.lists_valid and search.list_age > 0
        got = candidates()
        # the same substep by a full rescan of the grid (no lists)
        bound = float(model.bound_s.max())
        dev = np.sqrt(PS.max_velocity_deviation(v, model.m_s))
        PS.build_grid(x, 1.0 / (2 * bound + 2 * dev * h + search.margin), search.grid)
        PS.find_contacts(x, v, shape, search.face_n, search.uses_faces, search.particles,
                         search.active, search.graph, search.grid, search.lists, False, True, h,
                         search.margin, PS.NORMAL_ITERATIONS, PS.SELF_EXCLUSION, table,
                         search.overflow)
        assert got == candidates()
        checks[0] += 1
        selfs[0] += sum(model.body_s[j] == model.body_s[i] for i in range(model.particle_count)
                        for j, _n in got[i])
        return lost

    search.search = checked
    for f in range(24):
        sim.step(state, f)
    assert checks[0] == 24 * 4
    assert selfs[0] > 0  # the squashed ball did touch itself
    assert reused[0] > 0  # lists built in one substep served later ones


def test_full_contact_tables_stay_symmetric():
    """With a tiny contact capacity the tables overflow; a pair is then kept only if both
    sides list it (the rigid passes act on a soft partner through the partner's own table, so
    a one-sided pair would be pushed from one side only or by nobody), the rest counts as
    dropped and the guard says to raise the capacity."""
    soft = moved(G.ball(0.1, 0.02), (0.0, 0.0, 0.1))
    rigid = moved(G.box(3, 3, 2, 0.06), (-0.06, -0.06, 0.24))
    s = SolverSettings(substeps=4, contact_capacity=1)
    model = Model.build([soft, rigid], [Material(stiffness=0.3), RIGID], s, ground=Ground())
    sim = Simulator(model, s)
    state = State.rest(model, velocity=[[0.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    messages = []
    table = sim.work.pairs
    for f in range(12):
        stats = sim.step(state, f)
        messages += stats.guard_events
        for i in range(model.particle_count):
            for j in table.j[i, :table.count[i]]:
                assert i in table.j[j, :table.count[j]], (f, i, j)
    assert messages and all("raise contact_capacity" in m for m in messages)
    assert np.all(np.isfinite(state.x))


@pytest.mark.parametrize("soft", [False, True])
def test_no_tunnelling_between_bodies_at_20_m_per_s(soft):
    wall = G.box(1, 5, 5, 0.04, (0.0, -0.08, -0.08))  # a 4 cm thin wall in the x = 0 plane
    bullet = G.box(2, 2, 2, 0.04, (-0.3, -0.02, -0.02))
    s = SolverSettings(gravity=(0.0, 0.0, 0.0))
    mats = [RIGID, Material(stiffness=0.5 if soft else 1.0, self_collision=False)]
    model = Model.build([wall, bullet], mats, s, pins={0: np.arange(wall.particle_count)})
    state = State.rest(model, velocity=[[0.0, 0.0, 0.0], [20.0, 0.0, 0.0]])
    run(model, state, 4, s)
    xb = state.x[model.object_slice(1)]
    assert xb[:, 0].max() < 0.0, "the bullet passed through the wall"
    assert np.abs(state.x[model.object_slice(0)] - wall.x).max() < 1e-12  # pinned wall


def test_touching_bodies_part_freely_when_their_contact_does_not_push():
    # two soft boxes stretched 1.2× along x, 0.1 mm apart face to face, no gravity: each
    # contracts, so the facing particles part. A contact that does not push must not touch the
    # velocities: box a moves exactly as it does alone. (The velocity pass used to cut every
    # pair within 1 % of touching back to its separation speed before the solve: the faces,
    # 40.1 mm apart after contracting at 16 substeps per frame, were 46 mm apart after 12 frames
    # at 64 substeps and 236 mm at 256, the boxes flying apart.)
    spacing, stretch, gap = 0.1, 1.2, 1e-4
    a = G.box(3, 2, 2, spacing)
    right_a = 0.1 + stretch * 0.1  # a's stretched right face (rest centre x = 0.1)
    centre_b = right_a + spacing + gap + stretch * 0.1
    b = G.box(3, 2, 2, spacing, (centre_b - 0.1, 0.0, 0.0))
    s = SolverSettings(gravity=(0.0, 0.0, 0.0), substeps=64)
    mat = Material(stiffness=0.5, damping=0.0, self_collision=False)

    def stretched(model, centres):
        state = State.rest(model)
        for k, c in enumerate(centres):
            sl = model.object_slice(k)
            state.x[sl, 0] = c + stretch * (state.x[sl, 0] - c)
        return state

    both = Model.build([a, b], [mat, mat], s)
    alone = Model.build([a], [mat], s)
    st_both, st_alone = stretched(both, [0.1, centre_b]), stretched(alone, [0.1])
    sim_both, sim_alone = Simulator(both, s), Simulator(alone, s)
    probe = Simulator(both, s)  # one substep: the facing particles are contact candidates
    probe.work.load(stretched(both, [0.1, centre_b]))
    probe._substep(0.0)
    assert probe.work.pairs.count.sum() >= 2 * 4  # the 2 × 2 facing pairs, from both sides
    xa = both.object_slice(0)
    facing = np.isclose(a.x[:, 0], 0.2)
    start = st_both.x[xa][facing, 0].copy()
    for f in range(12):
        sim_both.step(st_both, f)
        sim_alone.step(st_alone, f)
        assert np.abs(st_both.x[xa] - st_alone.x).max() < 1e-12, f"frame {f}"
    assert start.mean() - st_alone.x[facing, 0].mean() > 5e-3  # it did contract (by ~12 mm)


@pytest.mark.parametrize("substeps", [64, 256])
def test_a_body_lifting_off_the_ground_is_not_held_by_its_old_penetration(substeps):
    # a soft box stretched 1.2× upwards, its bottom layer 2 mm inside the ground, no friction:
    # it contracts, and its bottom layer lifts off faster than the old penetration relaxes. The
    # ground gives that no push, so the velocity pass must leave it: after a frame the bottom
    # layer is as high as the same box's in the air. (The pass used to act on every penetrating
    # particle and set its speed to 0: the bottom layer stayed 0.0 mm above the ground at 64
    # substeps per frame and −0.78 mm at 256, and jumped off later, instead of 9.3 mm.)
    spacing, stretch, pen = 0.1, 1.2, 2e-3
    box = G.box(3, 3, 3, spacing)
    bottom = np.isclose(box.x[:, 2], 0.0)
    s = SolverSettings(substeps=substeps)
    mat = Material(stiffness=0.5, damping=0.0, self_collision=False, static_friction=0.0,
                   dynamic_friction=0.0)
    heights = []
    for ground in (Ground(), None):
        model = Model.build([box], [mat], s, ground=ground)
        state = State.rest(model)
        z = 0.1 + stretch * (state.x[:, 2] - 0.1)
        state.x[:, 2] = z + (spacing / 2 - pen) - z.min()
        run(model, state, 1, s)
        heights.append(state.x[bottom, 2].mean() - spacing / 2)
    on_ground, in_air = heights
    assert in_air > 5e-3  # it does lift (by ~9 mm)
    assert abs(on_ground - in_air) < 1e-4


def test_flat_ellipsoids_meeting_off_axis_collide():
    # two flat discs (1 cm thick, 10 cm radius) side by side, b 1 cm above a's top and 15 cm
    # to the side: the centre line is nearly horizontal, where the discs' radius is 10 cm, so
    # the centre-line radius test would see a 5 cm overlap at once and push them apart
    # sideways; the Minkowski-sum normal sees the 1 cm vertical gap, then the contact
    from naive_solver import contact_normal, shape_matrix, support

    radii = np.array([[0.1, 0.1, 0.01]])
    a = G.graph_from_points([[0.0, 0.0, 0.0]], 0.1, radii=radii)
    b = G.graph_from_points([[0.15, 0.0, 0.03]], 0.1, radii=radii)
    s = SolverSettings(gravity=(0.0, 0.0, 0.0), fps=1152.0, substeps=1)  # a frame = a substep
    model = Model.build([a, b], RIGID, s)
    state = State.rest(model, velocity=[[0.0, 0.0, 0.0], [0.0, 0.0, -0.5]])
    sim = Simulator(model, s)
    first_contact = None
    for f in range(192):
        before = state.v[0, 2]
        sim.step(state, f)
        ma, mb = (shape_matrix(state.q[k], radii[0]) for k in (0, 1))
        d = state.x[1] - state.x[0]
        n = contact_normal(ma, mb, d)
        gap = n @ d - support(ma, n) - support(mb, n)
        assert gap > -2e-3, (f, gap)  # they never pass into each other
        if first_contact is None and state.v[0, 2] != before:
            first_contact = d[2]
    # they met at the height where the spheroids touch along the Minkowski normal (the
    # offset meets the spheroid of doubled radii: dz = 0.02 √(1 − (0.15 / 0.2)²) = 1.32 cm,
    # less one substep of travel), not at the 3 cm where they start
    assert first_contact is not None
    assert 0.0132 - 0.5 / 1152 - 1e-4 < first_contact < 0.0132 + 1e-4, first_contact
    # an off-centre contact: linear momentum conserved; the discs part sideways only by the
    # tilt of the spheroids' surfaces where they touch (6.5° at the half-way point; a push
    # along the centre line would fire them sideways at about the impact speed): under a
    # tenth of it, under 1 cm over the run; both discs turned by the impact (the same way:
    # the contact forces are opposite at opposite levers)
    assert np.allclose(state.v[:, 2].mean(), -0.25, atol=1e-9)
    assert abs(state.v[:, 0].sum()) < 1e-9
    assert abs(state.v[1, 0] - state.v[0, 0]) < 0.05
    assert abs(state.x[1, 0] - state.x[0, 0] - 0.15) < 1e-2
    assert state.omega[0, 1] * state.omega[1, 1] > 0.0


def test_bounce_controls_rebound_without_nan_at_rest():
    heights = {}
    for bounce in (0.0, 0.8):
        ball = moved(G.ball(0.1, 0.05), (0.0, 0.0, 0.5))
        mat = Material(stiffness=1.0, bounce=bounce)
        s = SolverSettings()
        model = Model.build([ball], mat, s, ground=Ground(bounce=bounce))
        state = State.rest(model)
        sim = Simulator(model, s)
        top = []
        for f in range(30):
            sim.step(state, f)
            top.append(state.x[:, 2].mean())
        heights[bounce] = max(top[12:])  # after the impact (about frame 7)
        assert np.all(np.isfinite(state.x)) and np.all(np.isfinite(state.v))
    assert heights[0.0] < 0.16 and heights[0.8] > 0.25


# ---------------------------------------------------------------- damping, pins
def test_damping_keeps_rigid_rotation_of_a_soft_body():
    graph = G.box(3, 3, 3, 0.1)
    s = SolverSettings(gravity=(0.0, 0.0, 0.0))
    model = Model.build([graph], Material(stiffness=0.5, damping=0.5, self_collision=False), s)
    state = State.rest(model, angular_velocity=[[0.0, 0.0, 2.0]])
    rng = np.random.default_rng(2)
    state.v += rng.normal(size=state.v.shape) * 0.1  # wobble to damp
    m = mass_of(model)
    c = (m[:, None] * state.x).sum(0) / m.sum()
    L0 = (m[:, None] * np.cross(state.x - c, state.v)).sum(0)
    run(model, state, 12, s)
    c = (m[:, None] * state.x).sum(0) / m.sum()
    L1 = (m[:, None] * np.cross(state.x - c, state.v)).sum(0)
    assert abs(L1[2] / L0[2] - 1.0) < 0.05  # spin survives
    # non-rigid motion is gone: velocities are a rigid field v_cm + ω × r
    def non_rigid(state):
        c = (m[:, None] * state.x).sum(0) / m.sum()
        r = state.x - c
        vc = (m[:, None] * state.v).sum(0) / m.sum()
        ang = (m[:, None] * np.cross(r, state.v - vc)).sum(0)
        inertia = (m[:, None, None] * ((r * r).sum(1)[:, None, None] * np.eye(3)
                                       - r[:, :, None] * r[:, None, :])).sum(0)
        w = np.linalg.solve(inertia, ang)
        return np.abs(state.v - vc - np.cross(w, r)).max()

    assert non_rigid(state) < 0.01


def test_pinned_particles_follow_their_target():
    beam = G.cantilever(6, 2, 0.1)
    end = np.flatnonzero(beam.x[:, 0] < 1e-9)
    target = lambda t: beam.x[end] + [0.0, 0.0, 0.2 * t]  # noqa: E731
    s = SolverSettings()
    model = Model.build([beam], Material(stiffness=0.9, self_collision=False), s,
                        pins={0: Pin(end, target)})
    state = State.rest(model)
    run(model, state, 12, s)
    assert np.abs(state.x[end] - target(0.5)).max() < 1e-12


# ---------------------------------------------------------------- guard
def test_guard_stops_on_nan_with_frame_body_and_particle():
    # three separate bodies (no edges): the NaN stays in particle 1 of body 1 of object 0
    graph = G.graph_from_points([[0, 0, 0], [1, 0, 0], [2, 0, 0]], 0.1, body=[0, 1, 2])
    s = SolverSettings()
    model = Model.build([graph], Material(stiffness=0.5), s)
    state = State.rest(model)
    state.v[1] = np.nan
    before = state.copy()
    with pytest.raises(StabilityError, match="substeps") as err:
        Simulator(model, s).step(state, 17)
    assert err.value.frame == 17 and err.value.body == 1 and err.value.particle == 1
    assert "frame 17" in str(err.value) and "particle 1 of object 0" in str(err.value)
    assert np.array_equal(state.x, before.x)  # the state passed in is left as it was


def test_guard_stops_on_runaway_speed():
    graph = G.box(2, 2, 2, 0.1)
    s = SolverSettings(max_speed=50.0)
    model = Model.build([graph], RIGID, s)
    state = State.rest(model, velocity=[[100.0, 0.0, 0.0]])
    with pytest.raises(StabilityError, match="max_speed"):
        Simulator(model, s).step(state, 2)


def test_angular_velocity_per_substep_is_clamped():
    graph = G.graph_from_points([[0.0, 0.0, 0.0]], 0.1, radii=[[0.1, 0.05, 0.02]])
    s = SolverSettings(gravity=(0.0, 0.0, 0.0), substeps=2, max_rotation=0.5)
    model = Model.build([graph], RIGID, s)
    state = State.rest(model, angular_velocity=[[0.0, 0.0, 1.0e4]])
    run(model, state, 1, s)
    assert np.linalg.norm(state.omega[0]) <= 0.5 / s.substep_time * (1 + 1e-4)
    assert np.all(np.isfinite(state.q))


# ---------------------------------------------------------------- state files
def test_state_checkpoint_resumes_bit_identically(tmp_path):
    graph = G.jittered(G.box(3, 2, 2, 0.1, (0, 0, 0.2)), seed=8)
    s = SolverSettings(substeps=3)
    model = Model.build([graph], Material(stiffness=0.3), s, ground=Ground())
    a = State.rest(model)
    sim = Simulator(model, s)
    for f in range(3):
        sim.step(a, f)
    a.save(tmp_path / "ck.npz")
    b = State.load(tmp_path / "ck.npz")
    for f in range(3, 6):
        sim.step(a, f)
    sim2 = Simulator(model, s)
    for f in range(3, 6):
        sim2.step(b, f)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.q, b.q)


def test_soft_box_resting_on_the_ground_keeps_its_height():
    """Stiffness 0.5 (ω₀ ≈ 300 rad/s for a 1 cm-scale body) sags by about g/ω₀² under its own
    weight, not by a fraction of its height: the local clusters alone let an 8-layer, 8 cm lattice
    box sink to 84 % (and the 15 cm bunny to 50 %) on the ground; the whole-body cluster keeps it."""
    box = G.box(8, 8, 8, 0.01, origin=(0.0, 0.0, 0.006))
    s = SolverSettings()
    model = Model.build([box], [Material(stiffness=0.5)], s, ground=Ground())
    state = State.rest(model)
    sim = Simulator(model, s)
    for f in range(48):
        sim.step(state, f)
    assert np.ptp(state.x[:, 2]) >= 0.9 * np.ptp(box.x[:, 2])


# ---------------------------------------------------------------- rigid bodies meet contacts as bodies
def _tilted_box(z=0.3):
    from opd_core.quaternion import quat_multiply_np

    qx = np.array([np.cos(np.radians(10)), np.sin(np.radians(10)), 0.0, 0.0])  # 20° about x
    qy = np.array([np.cos(np.radians(5)), 0.0, np.sin(np.radians(5)), 0.0])    # 10° about y
    return moved(G.box(4, 4, 4, 0.05), (0.0, 0.0, z), quat_multiply_np(qy, qx))


def test_a_frictionless_ground_pushes_a_landing_rigid_body_only_along_its_normal():
    # a tilted box lands on a corner, tips and slaps down: without friction the ground's
    # impulses are vertical, so the mass centre keeps its horizontal position exactly (a fit to
    # pushed-out particles pinned the contact points and slid it by a different amount at every
    # substep count)
    box = _tilted_box()
    frictionless = Material(stiffness=1.0, static_friction=0.0, dynamic_friction=0.0)
    s = SolverSettings()
    model = Model.build([box], frictionless, s,
                        ground=Ground(static_friction=0.0, dynamic_friction=0.0))
    state = State.rest(model)
    m = model.to_input_order(model.m_s)
    c0 = (m[:, None] * state.x).sum(0) / m.sum()
    stats = run(model, state, 24, s)
    c = (m[:, None] * state.x).sum(0) / m.sum()
    assert np.abs(c[:2] - c0[:2]).max() < 1e-9
    assert c[2] < c0[2] - 0.1  # it did land
    assert np.isfinite(stats[-1].kinetic_energy)


def test_a_tilted_rigid_box_landing_with_friction_converges_as_substeps_double():
    box = _tilted_box()
    finals = []
    for substeps in (16, 32, 64, 128):
        s = SolverSettings(substeps=substeps)
        model = Model.build([box], RIGID, s, ground=Ground())
        state = State.rest(model)
        run(model, state, 24, s)
        finals.append(state.x.copy())
    d = [float(np.sqrt(((finals[k] - finals[-1]) ** 2).sum(1).mean())) for k in range(3)]
    # first order: each doubling at least ~halves the distance to the finest run
    assert d[1] < 0.7 * d[0] and d[2] < 0.7 * d[1], d
    assert d[2] < 0.01 * 0.2  # under 1 % of the box's size


def test_a_rigid_box_resting_on_a_soft_box_does_not_gain_energy():
    # the soft side takes most of a contact's push; the rigid box used to ignore what it could
    # not see and pump energy into the pair (a stack exploded at fine substeps)
    base = moved(G.box(3, 3, 3, 0.1), (0.0, 0.0, 0.0502))
    top = moved(G.box(3, 3, 3, 0.1), (0.03, 0.02, 0.45))
    for substeps in (12, 48):
        s = SolverSettings(substeps=substeps)
        model = Model.build([base, top], [Material(stiffness=0.9), RIGID], s, ground=Ground())
        state = State.rest(model)
        m = model.to_input_order(model.m_s)
        sim = Simulator(model, s)
        energy = []
        for f in range(24):
            stats = sim.step(state, f)
            energy.append(stats.kinetic_energy + stats.potential_energy)
        e0 = float((m * 9.81 * State.rest(model).x[:, 2]).sum())
        assert max(energy) <= e0 * (1 + 1e-3), (substeps, e0, max(energy))
        if substeps >= 48:  # (at 12 it creeps sideways and slides off after ~0.7 s)
            top_z = state.x[model.object_slice(1), 2].mean()
            assert top_z > 0.3, (substeps, top_z)  # it rests on the soft box


# --------------------------------------------------------------------------- flat faces
def _generated_box(size, centre, count):
    from opd_core.generator import GeneratorSettings, generate_graph
    from test_generator_common import box as box_mesh

    v, f = box_mesh(size, centre)
    return generate_graph(v, f, GeneratorSettings(num_candidate_centers=count, seed=0))


@pytest.fixture(scope="module")
def flat_boxes():
    """A rigid 15 cm box 30 cm above a rigid 30 × 30 × 15 cm one resting on the ground, 2 cm
    off-centre (the gallery's time-step scene with a rigid lander)."""
    lander = _generated_box((0.3, 0.3, 0.15), (0.0, 0.0, 0.075), 64)
    dropper = _generated_box((0.15, 0.15, 0.15), (0.02, 0.0, 0.525), 27)
    return lander, dropper


@pytest.mark.parametrize("substeps", [200, 240, 256])
def test_box_dropped_flat_on_a_box_lands_flat_at_any_step(flat_boxes, substeps):
    """Two flat faces must close together. With face normals used only within 15° (to 35°) of
    the Minkowski normal, the pairs of particles offset further across the faces measured larger
    gaps: at 240 substeps per frame four contacts off to one side closed alone, gave the box
    8 rad/s of spin and it tumbled off the other box (at 200 and 256 it landed flat). It lands
    flat at every step count and rests on top, within 1 mm and 1°."""
    settings = SolverSettings(fps=100.0 / 3.0, substeps=substeps, iterations=1)
    model = Model.build(list(flat_boxes), Material(stiffness=1.0), settings, ground=Ground())
    state = State.rest(model)
    sim = Simulator(model, settings)
    top = model.object_slice(1)
    for f in range(16):
        sim.step(state, f)
    rest = flat_boxes[1].x
    centre = state.x[top].mean(0)
    # (its faces meet: the bottom at the other's top, 30 cm below where it started)
    drop = centre - rest.mean(0)
    assert np.abs(drop - [0.0, 0.0, -0.3]).max() < 1e-3, drop
    # no tilt: the box's particles keep their rest offsets up to a turn about z
    r = state.x[top] - centre
    r0 = rest - rest.mean(0)
    assert np.abs(r[:, 2] - r0[:, 2]).max() < np.sin(np.radians(1.0)) * 0.15
    assert np.abs(state.omega[top]).max() < 0.05 and np.abs(state.v[top]).max() < 0.05


def test_face_blend_is_continuous_and_exact_on_a_face():
    """The contact normal between two bodies' particles is a continuous function of the
    Minkowski normal (picking the best-agreeing face normal jumped by 15° where a's and −b's
    agreed equally), and it is a's face normal itself when only that one is near."""
    from opd_core.solver.pair_search import face_blend

    tilt = np.radians(30.0)
    face_n = np.array([[0.0, 0.0, 1.0], [-np.sin(tilt), 0.0, -np.cos(tilt)]])  # −b: 30° from a
    angles = np.radians(np.linspace(-30.0, 70.0, 4001))
    out = np.array([face_blend(face_n, 0, 1, np.sin(t), 0.0, np.cos(t)) for t in angles])
    assert np.allclose(np.linalg.norm(out, axis=1), 1.0)
    step = np.linalg.norm(np.diff(out, axis=0), axis=1)
    assert step.max() < 5 * (angles[1] - angles[0]), np.degrees(step.max())
    # within 20° of a and more than 40° from −b: exactly a's normal
    t = np.radians(-15.0)
    assert np.allclose(face_blend(face_n, 0, 1, np.sin(t), 0.0, np.cos(t)), (0.0, 0.0, 1.0), atol=1e-15)
    # without face normals: the Minkowski normal untouched
    none = np.zeros((2, 3))
    assert face_blend(none, 0, 1, 0.6, 0.0, 0.8) == (0.6, 0.0, 0.8)
