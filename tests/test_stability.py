"""Stiff and extreme cases: every one finishes with finite, physically sane output, or stops
with the stability guard's clear message. Never NaN, never a silent explosion.

Bounds, all relative to the particle radius r (the largest semi-axis of the scene's particles)
or to the scene's own energy, so they hold at any scale:

- ground penetration of any ellipsoid (support distance below the ground): at most 0.5 r;
- speed: at most the free-fall speed from the starting height plus the initial speed, ×1.5;
- energy (kinetic + gravitational): never more than 1 % above the initial total;
- pinned particles: exactly where the pin holds them.
"""

from __future__ import annotations

import numpy as np
import pytest
from solver_graphs import ball, box, chain, graph_from_points

from opd_core.errors import StabilityError
from opd_core.graph import ParticleGraph
from opd_core.quaternion import quat_to_matrix_np
from opd_core.solver import Ground, Material, Model, SolverSettings, Simulator, State

G = 9.81


class Run:
    """Simulate ``frames`` frames and record what the bounds need."""

    def __init__(self, graphs, materials, settings, ground=None, pins=None, velocity=None,
                 angular_velocity=None, frames=24):
        self.model = Model.build(graphs, materials, settings, ground=ground, pins=pins)
        self.state = State.rest(self.model, velocity=velocity, angular_velocity=angular_velocity)
        self.radii = np.concatenate([g.radii for g in graphs])
        self.masses = np.concatenate([g.m for g in graphs])
        self.r = float(self.radii.max())
        self.ground = ground
        self.settings = settings
        self.x0 = self.state.x.copy()
        self.energy0 = self.energy()
        self.stats = []
        self.guard: StabilityError | None = None
        self.max_energy = self.energy0
        self.min_support = self.support_min()
        sim = Simulator(self.model, settings)
        for f in range(1, frames + 1):
            try:
                self.stats.append(sim.step(self.state, f))
            except StabilityError as exc:
                self.guard = exc
                break
            assert np.all(np.isfinite(self.state.x)) and np.all(np.isfinite(self.state.v))
            assert np.all(np.isfinite(self.state.q)) and np.all(np.isfinite(self.state.omega))
            self.max_energy = max(self.max_energy, self.energy())
            self.min_support = min(self.min_support, self.support_min())

    def energy(self) -> float:
        """Translational + rotational (solid ellipsoids: I = m/5 (b²+c², a²+c², a²+b²)) + gravity."""
        g = np.asarray(self.settings.gravity)
        ke = 0.5 * float(np.sum(self.masses * np.sum(self.state.v**2, axis=1)))
        rot = quat_to_matrix_np(self.state.q)
        w_local = np.einsum("nji,nj->ni", rot, self.state.omega)  # Rᵀ ω
        r2 = self.radii**2
        inertia = self.masses[:, None] / 5.0 * (r2.sum(axis=1, keepdims=True) - r2)
        ke_rot = 0.5 * float(np.sum(inertia * w_local**2))
        pe = -float(np.sum(self.masses * (self.state.x @ g)))
        return ke + ke_rot + pe

    def support_min(self) -> float:
        """Lowest point of any ellipsoid above the ground (negative: penetration)."""
        if self.ground is None:
            return np.inf
        n = np.asarray(self.ground.normal)
        rot = quat_to_matrix_np(self.state.q)
        local_n = np.einsum("nji,j->ni", rot, n)  # Rᵀ n
        support = np.sqrt(np.sum((local_n * self.radii) ** 2, axis=1))
        return float(np.min(self.state.x @ n - support - self.ground.height))

    def max_speed(self) -> float:
        return float(np.max(np.linalg.norm(self.state.v, axis=1)))

    def check_sane(self, drop_height: float = 0.0, v0: float = 0.0) -> None:
        if self.guard is not None:
            msg = str(self.guard)
            assert "substeps" in msg and self.guard.frame >= 1, msg
            return
        assert self.min_support >= -0.5 * self.r, (self.min_support, self.r)
        assert self.max_speed() <= 1.5 * (np.sqrt(2 * G * max(drop_height, 0.0)) + v0) + 1e-9
        scale = max(abs(self.energy0), 1e-12)
        assert self.max_energy <= self.energy0 + 0.01 * scale + 1e-12, (self.max_energy, self.energy0)


def neighbour_change(run: Run, graph: ParticleGraph) -> float:
    e = graph.edges()
    rest = np.linalg.norm(graph.x[e[:, 0]] - graph.x[e[:, 1]], axis=1)
    now = np.linalg.norm(run.state.x[e[:, 0]] - run.state.x[e[:, 1]], axis=1)
    return float(np.sqrt(np.mean(((now - rest) / rest) ** 2)))


# ----------------------------------------------------------------------------- stiffness
def test_rigid_with_one_substep_at_24_fps():
    g = box(4, 3, 3, 0.1, origin=(0, 0, 0.5))
    run = Run([g], [Material(stiffness=1.0)], SolverSettings(fps=24, substeps=1), Ground(), frames=36)
    run.check_sane(drop_height=0.5)
    assert run.guard is None
    assert neighbour_change(run, g) < 0.02


@pytest.mark.parametrize("stiffness", [0.0, 1e-6, 0.005])
def test_zero_and_near_zero_stiffness(stiffness):
    g = box(3, 3, 3, 0.1, origin=(0, 0, 0.3))
    run = Run([g], [Material(stiffness=stiffness)], SolverSettings(), Ground(), frames=36)
    run.check_sane(drop_height=0.3)


# ----------------------------------------------------------------------------- masses and pins
def test_mass_ratio_1000_in_contact_sideways():
    light = box(2, 2, 2, 0.1, origin=(0, 0, 0.05), density=10.0)
    heavy = box(2, 2, 2, 0.1, origin=(0.5, 0, 0.05), density=10000.0)
    run = Run([light, heavy], [Material(stiffness=0.5), Material(stiffness=0.5)], SolverSettings(),
              Ground(), velocity=[[0, 0, 0], [-2.0, 0, 0]], frames=24)
    run.check_sane(drop_height=0.0, v0=2.0)


def test_mass_ratio_1000_stacked():
    """A rigid box 1000 times heavier resting on a light one on the ground. Bounds: the sane
    ones (penetration under half a particle radius, energy never above the start) and the
    heavy box stays on top of the light one (half a radius clear). Shock propagation through
    the stack makes the ground hold the heavy box through the light one; before it, the heavy
    box pushed the light one 10 cm into the ground."""
    light = box(3, 3, 2, 0.1, origin=(0, 0, 0.05), density=10.0)
    heavy = box(3, 3, 2, 0.1, origin=(0, 0, 0.26), density=10000.0)
    run = Run([light, heavy], [Material(stiffness=1.0), Material(stiffness=1.0)], SolverSettings(),
              Ground(), frames=36)
    run.check_sane(drop_height=0.06)
    assert run.guard is None
    lo_top = run.state.x[: light.particle_count, 2].max()
    hi_bottom = run.state.x[light.particle_count :, 2].min()
    assert hi_bottom > lo_top + 0.5 * run.r


def test_all_particles_pinned_nothing_moves():
    g = box(3, 3, 3, 0.1, origin=(0, 0, 1.0))
    pins = {0: np.arange(g.particle_count)}
    run = Run([g], [Material(stiffness=0.3)], SolverSettings(), Ground(), pins=pins, frames=12)
    assert run.guard is None
    assert np.array_equal(run.state.x, run.x0)


def test_one_pin_holds_a_hanging_body():
    g = chain(6, 0.1, origin=(0, 0, 1.0))
    run = Run([g], [Material(stiffness=0.2)], SolverSettings(), None, pins={0: [0]}, frames=72)
    run.check_sane(drop_height=0.6)
    assert run.guard is None
    assert np.array_equal(run.state.x[0], run.x0[0])
    # it swings down under the pin and stays attached: every particle within the chain length
    dist = np.linalg.norm(run.state.x - run.x0[0], axis=1)
    assert dist.max() <= 0.5 * 1.5 and run.state.x[1:, 2].mean() < 1.0 - 0.05


# ----------------------------------------------------------------------------- degenerate bodies
@pytest.mark.parametrize("count", [1, 2])
def test_bodies_of_one_and_two_particles(count):
    g = chain(count, 0.1, origin=(0, 0, 0.4))
    run = Run([g], [Material(stiffness=0.5)], SolverSettings(), Ground(), frames=36)
    run.check_sane(drop_height=0.4)
    assert run.guard is None


@pytest.mark.parametrize("radii", [(0.1, 0.1, 0.001), (0.1, 0.001, 0.001)], ids=["flat", "needle"])
def test_very_flat_and_needle_ellipsoids(radii):
    pts = np.array([[0.0, 0.0, 0.3], [0.15, 0.0, 0.3], [0.3, 0.0, 0.35]])
    rot = np.array([[1.0, 0, 0, 0], [np.cos(0.4), np.sin(0.4), 0, 0], [np.cos(0.8), 0, np.sin(0.8), 0]])
    g = graph_from_points(pts, 0.1, radii=np.tile(radii, (3, 1)), q=rot, reach=0.8)
    run = Run([g], [Material(stiffness=0.5)], SolverSettings(), Ground(), frames=36)
    run.check_sane(drop_height=0.4)


def test_coincident_particle_centres():
    pts = np.array([[0.0, 0.0, 0.3], [0.0, 0.0, 0.3], [0.1, 0.0, 0.3]])
    g = graph_from_points(pts, 0.05, reach=1.2)
    run = Run([g], [Material(stiffness=0.5)], SolverSettings(), Ground(), frames=24)
    run.check_sane(drop_height=0.3)


def test_deeply_interpenetrating_bodies_separate_without_exploding():
    """Two soft balls started half inside each other (centres 0.1 apart, radius 0.2) separate
    without exploding. Bounds: no guard event, speeds below 3 particle sizes per frame, the
    centres pushed apart, and without gravity and ground the total momentum stays zero to
    round-off (the pair contacts' mass splitting gives both sides of a contact the same
    impulse; before, the pair drove itself to 15 m/s)."""
    a = ball(0.2, 0.1, centre=(0, 0, 0.3))
    b = ball(0.2, 0.1, centre=(0.1, 0, 0.3))
    mats = [Material(stiffness=0.5), Material(stiffness=0.5)]
    run = Run([a, b], mats, SolverSettings(), Ground(), frames=48)
    assert run.guard is None
    assert run.max_speed() < 3 * run.r * 24
    ca = run.state.x[: a.particle_count].mean(0)
    cb = run.state.x[a.particle_count :].mean(0)
    assert np.linalg.norm(ca - cb) > 0.1  # pushed apart
    free = Run([a, b], mats, SolverSettings(gravity=(0.0, 0.0, 0.0)), None, frames=24)
    assert free.guard is None
    momentum = (free.masses[:, None] * free.state.v).sum(0)
    assert np.abs(momentum).max() < 1e-9 * free.masses.sum() * free.max_speed()
    assert free.max_speed() < 3 * free.r * 24


# ----------------------------------------------------------------------------- fast impacts
def test_50_mps_into_the_ground():
    g = box(3, 3, 3, 0.1, origin=(0, 0, 0.5))
    run = Run([g], [Material(stiffness=1.0)], SolverSettings(), Ground(), velocity=[[0, 0, -50.0]],
              frames=12)
    run.check_sane(drop_height=0.5, v0=50.0)
    if run.guard is None:
        assert run.state.x[:, 2].min() > 0.0  # never passed through


def test_50_mps_into_another_body():
    target = box(3, 3, 3, 0.1, origin=(0, 0, 0.05))
    bullet = box(2, 2, 2, 0.1, origin=(0.05, 0.05, 1.5))
    run = Run([target, bullet], [Material(stiffness=1.0), Material(stiffness=1.0)], SolverSettings(),
              Ground(), velocity=[[0, 0, 0], [0, 0, -50.0]], frames=6)
    run.check_sane(drop_height=1.5, v0=50.0)
    if run.guard is None:
        top = run.state.x[: target.particle_count, 2].max()
        assert run.state.x[target.particle_count :, 2].min() > top  # stopped on top, not inside


# ----------------------------------------------------------------------------- conservation
def test_no_gravity_no_ground_conserves_momentum():
    g = ball(0.2, 0.1)
    settings = SolverSettings(gravity=(0.0, 0.0, 0.0))
    run = Run([g], [Material(stiffness=0.5, damping=0.0)], settings, None,
              velocity=[[0.3, -0.2, 0.1]], angular_velocity=[[0.0, 0.0, 3.0]], frames=1)
    m = run.masses[:, None]
    p0 = np.sum(m * np.array([0.3, -0.2, 0.1]), axis=0)
    sim = Simulator(run.model, settings)
    state = State.rest(run.model, velocity=[[0.3, -0.2, 0.1]], angular_velocity=[[0.0, 0.0, 3.0]])
    c = np.sum(m * state.x, 0) / m.sum()
    L0 = np.sum(m * np.cross(state.x - c, state.v), 0)
    for f in range(1, 25):
        sim.step(state, f)
    p = np.sum(m * state.v, 0)
    c = np.sum(m * state.x, 0) / m.sum()
    L = np.sum(m * np.cross(state.x - c, state.v), 0)
    assert np.allclose(p, p0, rtol=1e-9, atol=1e-12 * np.abs(p0).max())
    # orbital angular momentum of the particle centres (spins of the ellipsoids aside): within 2 %
    assert np.linalg.norm(L - L0) <= 0.02 * np.linalg.norm(L0)


def test_long_run_energy_never_grows():
    """10,000 substeps of a spinning soft ball without gravity or damping.

    The measured energy (translational + rotational) leaves out the elastic energy stored in the
    compliant shape-matching constraints, so it may swing while the ball wobbles; the bound is on
    the swing (1e-4 of the total) and on the trend: the second half never holds more energy on
    average than the first half did, and nothing ends above the start by more than 1e-5.
    """
    g = ball(0.2, 0.1)
    settings = SolverSettings(gravity=(0.0, 0.0, 0.0), substeps=100)
    energies = []

    class Recorded(Run):
        def energy(self) -> float:
            e = super().energy()
            energies.append(e)
            return e

    run = Recorded([g], [Material(stiffness=0.3, damping=0.0)], settings, None,
                   velocity=[[0.0, 0.0, 0.0]], angular_velocity=[[1.0, 2.0, 0.5]], frames=100)
    assert run.guard is None
    e = np.array(energies[1:])  # one value per frame (the first is the initial energy)
    rel = (e - run.energy0) / run.energy0
    assert rel.size >= 100 and np.all(np.isfinite(rel))
    assert rel.max() <= 1e-4, rel.max()
    half = rel.size // 2
    assert rel[half:].mean() <= rel[:half].mean() + 1e-6, (rel[:half].mean(), rel[half:].mean())
    assert rel[-1] <= 1e-5, rel[-1]


# ----------------------------------------------------------------------------- scale
def test_millimetre_and_kilometre_scenes_behave_alike():
    """The same scene scaled by s with the same gravity is the same motion with time scaled by
    √s (Froude similarity): so scale the frame rate by 1/√s and the initial speed by √s, and
    every frame's positions must scale by s."""
    finals = []
    for s in (1e-3, 1.0, 1e3):
        g = box(3, 2, 2, 0.1, origin=(0, 0, 0.3))
        g = ParticleGraph(g.x * s, g.q, g.radii * s, g.m * s**3, g.nbr_ptr, g.nbr_idx, g.body, g.meta,
                          g.normal)
        settings = SolverSettings(fps=24.0 / np.sqrt(s))
        run = Run([g], [Material(stiffness=0.3, damping=0.0)], settings, Ground(),
                  velocity=[[0.5 * np.sqrt(s), 0, 0]],
                  frames=24)
        assert run.guard is None
        run.check_sane(drop_height=0.3 * s, v0=0.5 * np.sqrt(s))
        finals.append(run.state.x / s)
    assert np.allclose(finals[0], finals[1], atol=1e-6) and np.allclose(finals[2], finals[1], atol=1e-6)
