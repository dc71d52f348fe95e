"""Oriented-particle solver (Müller & Chentanez 2011) on Position Based Dynamics, in numba.

Public API (the bake driver, the add-on, the benchmarks and the tests use only these)::

    from opd_core.solver import Material, Ground, SolverSettings, Model, State, Simulator, StepStats

    settings = SolverSettings(fps=24.0, substeps=12, iterations=1, gravity=(0, 0, -9.81))
    model = Model.build([graph_a, graph_b],                  # ParticleGraphs in WORLD space
                        [Material(stiffness=1.0), Material(stiffness=0.05)],
                        settings, ground=Ground(height=0.0),
                        pins={1: [0, 5, 9]})                 # object -> graph-local indices
    state = State.rest(model, velocity=[[0, 0, -2], [0, 0, 0]])   # per-object (K, 3) or None
    sim = Simulator(model, settings)
    sim.compile()                                            # -> JIT seconds (used stages only)
    for frame in range(1, 49):
        stats = sim.step(state, frame)                       # in place; StepStats

- :class:`Material` ``(stiffness=0.5, damping=0.05, bounce=0.0, static_friction=0.5,
  dynamic_friction=0.4, self_collision=True)``; stiffness 0.005 is soft, 1 is rigid. The numbers
  mean the same at any substeps × iterations (XPBD compliance; see :mod:`.settings`).
- :class:`Ground` ``(height=0.0, static_friction=0.6, dynamic_friction=0.5, bounce=0.0,
  normal=(0, 0, 1))``.
- :class:`SolverSettings` ``(fps=24.0, substeps=12, iterations=1, gravity=(0, 0, -9.81),
  max_speed=500.0, max_rotation=0.5, contact_capacity=16, rotation_iterations=4)``.
- :class:`Collider` ``(vertices, faces, static_friction=0.5, dynamic_friction=0.4)``: a static
  world-space triangle mesh (:mod:`.colliders`).
- :meth:`Model.build` ``(graphs, materials, settings, ground=None, pins=None, colliders=None)``:
  ``model.object_offsets`` (K+1,), ``model.object_of_particle`` (N,), ``model.body_of_particle``
  (N,) in input order; ``model.stages()`` says which features it uses. Pins: ``{k: indices}``,
  ``{k: (indices, target)}`` or ``{k: Pin(indices, target)}`` with ``target(t) -> (P, 3)``.
  Goals: ``goals={k: Goal(weights, target, stiffness, damping)}``, ``target(t) -> (n_k, 3)``:
  particles pulled towards an animation (:mod:`.goal_springs`). Forces:
  ``forces=[ForceField(kind="wind", strength, direction, drag, ...), ...]``: wind and point
  forces with their drag (:mod:`.force_fields`).
- :class:`State` ``x, v, q, omega`` (N,3)/(N,3)/(N,4)/(N,3) float64 in input order (object k's
  particles in its graph's order), ``time``; ``State.rest(model, velocity, angular_velocity)``,
  ``copy()``, ``save(path)``, ``State.load(path)``.
- :class:`Simulator` ``(model, settings)``: ``compile() -> seconds``, ``step(state, frame) ->
  StepStats`` (raises :class:`~opd_core.errors.StabilityError` naming frame, body, particle and the
  fix; the state passed in is then unchanged), ``stage_names()`` (the stages this scene runs).
- :class:`StepStats`: ``max_speed, max_penetration, shape_residual, kinetic_energy,
  potential_energy, guard_events``.

Where things are:

- :mod:`.simulator` — the substep as the method's sequence over a list of stages
  (:data:`.simulator.STAGES`); :mod:`.workspace` — the arrays the stages share;
- :mod:`.stages` — one module per stage: prediction, pins, soft shape matching, plane contacts
  (ground, colliders), pair contacts, rigid fit / rigid-body contacts / rigid poses, damping;
- :mod:`.pair_search` — contact candidates between particles (hash grid, Verlet lists, narrow
  phase); :mod:`.colliders` — collider meshes, their triangle grid and planes;
- kernels: :mod:`.shape_matching` (clusters, whole-body fits), :mod:`.contacts` (plane and pair
  response, friction), :mod:`.rigid_contacts` and :mod:`.rigid_velocities` (rigid bodies'
  position and velocity passes), :mod:`.integrate` (prediction, velocity update, damping),
  :mod:`.linalg` (3×3 and quaternion algebra); their arguments are grouped in
  :mod:`.records`;
- :mod:`.model`, :mod:`.state`, :mod:`.settings` — static model, time-varying state, settings.

Design, in one paragraph each (details in the module docstrings and ``docs/method.md``):

- *Rigid at any resolution*: stiffness 1 makes a body one whole-body shape-matching cluster
  (:mod:`.shape_matching`); every iteration ends with the exact best rigid transform, so the
  neighbour distances do not change at 1k, 10k or 100k particles. Pinned rigid bodies take
  their contacts into that fit as heavy points; all others meet contacts as bodies.
  Soft bodies use the per-particle clusters of the paper *and* the same whole-body fit as one
  more cluster: each soft particle is pulled toward (1 − w)·(mean local goal) + w·(body goal),
  w = ``stages.soft.BODY_GOAL_WEIGHT`` = 0.2. Local clusters alone restore a deformation
  spanning k particles only at a rate ∝ 1/k² (a Jacobi smoother), so large bodies would sag.
- *Material independent of the solver*: XPBD compliance per particle, α = 1/(m ω₀²) with
  ω₀ = √(s/(1−s))/T from the stiffness and the body's own time scale T ∝ √(its size) (Froude:
  a scene scaled to 1 mm or 1 km behaves alike; :mod:`.settings`). The goal springs are
  damped at the ratio ζ₀ = 0.5 (undamped, their ringing would make every bake depend on the
  substeps); damping and bounce are rates / restitutions.
- *Prediction*: besides the exact quaternion update, every particle of an unpinned body gets
  the centripetal term of its body's rotation (:func:`.integrate.predict`), so a free spin
  keeps its angular momentum.
- *Contacts of particles*: ground half-space with the ellipsoid support distance; spatial
  hash + Minkowski sum normal for particle pairs, leaned towards the mesh's face normals
  between bodies (flat faces meet flat), speculative between bodies (no tunnelling),
  Coulomb friction at position level; an overlap already there at the substep's start is
  pushed out at a rate, not at once. Velocity passes after the position solve (Müller et al.
  2020): ground contacts leave with v_n = e·|ṽ_n| (0 when resting), so the rebound is e² × the
  drop height at any substep size, and a pair push-out gives no speed.
- *Contacts of rigid bodies*: XPBD rigid-body contacts against the ground, colliders and other
  bodies with generalized inverse masses, in Jacobi passes (order does not matter: a box
  resting on a face stays level), static friction on resting contacts; then a
  sequential-impulse velocity pass from the velocity before the solve (push-outs give no
  speed): restitution on impacts, Coulomb friction on the whole-substep normal impulse; shock
  propagation up stacks.
- *Static mesh colliders*: the ground contact on a plane per particle — n from the closest
  point on the nearby triangles (a grid built once, cells of the particles' size), height n·c —
  found once per substep within the bounding radius plus the substep's motion.
- *Only what a scene uses*: a stage the scene does not need is not built, so its kernels are
  never called and never compiled. Models under ``simulator.SERIAL_BELOW`` particles run
  their kernels on one thread (thread start-up costs more than the work; same bits).

Results are bit-identical across runs and for any ``NUMBA_NUM_THREADS``: kernels gather (each
particle reads the clusters and contacts that concern it and writes only its own row) and body
reductions use fixed chunks summed in order.
"""

from __future__ import annotations

from .colliders import Collider
from .force_fields import ForceField
from .model import Goal, Model, Pin
from .settings import Ground, Material, SolverSettings
from .simulator import Simulator, StepStats
from .state import State

__all__ = ["Material", "Ground", "Collider", "ForceField", "SolverSettings", "Model", "Pin", "Goal", "State", "Simulator", "StepStats"]
