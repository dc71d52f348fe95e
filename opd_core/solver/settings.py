"""Materials, ground and solver settings: frozen dataclasses validated on construction.

Material parameters mean the same thing at any ``substeps`` × ``iterations``:

- ``stiffness`` s ∈ [0, 1] keeps the seed project's meaning at a reference step T, where plain
  PBD with one iteration moved a particle the fraction s of the way to its goal per step. We
  turn that into an XPBD compliance (Macklin et al. 2016): each particle is tied to its local
  and to its whole-body shape-matching goal by springs of angular frequency
  ω₀ = √(s / (1 − s)) / T, i.e. compliance α = 1 / (m ω₀²).
  T is relative to the body's own size L (its radius of gyration at rest):
  T = ``REFERENCE_STEP`` · √(L / ``REFERENCE_LENGTH``) = 1/300 s · √(L / 0.1 m), the Froude time
  scale √(L/g) with the standard g, so the same body scaled to 1 mm or 1 km with the same
  gravity (frames scaled by √scale) moves alike: the sag under gravity relative to the body's
  size depends on s alone: about g/(w ω₀² L) ≈ 5.5·10⁻³ (1 − s)/s with the whole-body goal
  weight w = 0.2 (0.5 % at s = 0.5; soft at 0.005). With XPBD's λ the result
  no longer depends on the iteration count, and as substeps shrink it converges to the motion of
  that spring system. s = 1 is rigid (α = 0, see :mod:`.shape_matching`).
- The goal springs are damped: the non-rigid velocity (relative to the body's rigid motion,
  Müller et al. 2007 §3.5) decays at the rate 2 ζ₀ ω₀ with the damping ratio ζ₀ =
  ``GOAL_DAMPING_RATIO`` = 0.5, so a wobble dies within about one period. Undamped, the
  springs ring far above what a frame rate shows, store a landing's impact energy and give it
  back as an elastic rebound that only very fine substeps (ω₀h < 0.3) resolve, so coarse and
  fine bakes of one scene would differ by most of the body's size and the error-against-run-time
  report could not converge. Damped, a soft body still deforms on impact, wobbles a little and
  returns to its shape, and its motion converges at first order as the substeps shrink
  (``docs/accuracy.md``).
- ``damping`` d ∈ [0, 1) is the fraction of the non-rigid velocity removed per reference step T
  (the body's, as above) on top of that; a substep h removes
  1 − (1 − d)^(h / T) · exp(−2 ζ₀ ω₀ h).
- ``bounce`` e ∈ [0, 1] is a restitution: the normal approach velocity of a new contact comes back
  as e times itself. It replaces the seed's σ filter (σ = 1000 ≈ e = 1, σ = 0.01 ≈ e = 0) and never
  divides by a speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .. import defaults as D
from .. import validate as V
from ..errors import InputError

#: Step of the seed project (s) at which ``stiffness`` and ``damping`` keep their old meaning
#: for a body of radius of gyration ``REFERENCE_LENGTH``.
REFERENCE_STEP = 1.0 / 300.0
#: Body size (m, radius of gyration) whose reference step is ``REFERENCE_STEP``.
REFERENCE_LENGTH = 0.1
#: Damping ratio ζ₀ of the goal springs (1 would be critical). See the module docstring.
GOAL_DAMPING_RATIO = 0.5


#: Reference step of the goal springs (:class:`~.model.Goal`) for a body of radius of gyration
#: ``REFERENCE_LENGTH``: goal stiffness s pulls with ω₀ = √(s/(1 − s)) / T_goal, T_goal ∝ √L
#: like ``reference_step``. Ten times the material's, so that the range an artist uses shows
#: (Blender's Soft Body goal): hanging from its goals at s = 0.5 a body of radius of gyration
#: 0.1 m swings at ~5 Hz and sags g/ω₀² ≈ 1 cm; at s = 0.1 it swings at ~1.6 Hz, the lag and
#: overshoot of a jiggle; at s = 0.99 at ~50 Hz, barely off its animation.
GOAL_REFERENCE_STEP = 1.0 / 30.0


def reference_step(length: float = REFERENCE_LENGTH) -> float:
    """The reference step T (s) of a body of radius of gyration ``length`` (m): ∝ √length."""
    return REFERENCE_STEP * math.sqrt(max(float(length), 1e-300) / REFERENCE_LENGTH)


def goal_reference_step(length: float = REFERENCE_LENGTH) -> float:
    """The goal springs' reference step (s) of a body of radius of gyration ``length`` (m)."""
    return GOAL_REFERENCE_STEP * math.sqrt(max(float(length), 1e-300) / REFERENCE_LENGTH)


def spring_omega(stiffness: float, step: float = REFERENCE_STEP) -> float:
    """Angular frequency ω₀ (rad/s) of the goal springs of a material with ``stiffness`` < 1."""
    s = float(stiffness)
    if s >= 1.0:
        return math.inf
    return math.sqrt(s / (1.0 - s)) / step


def compliance_ratio(stiffness: float, h: float, step: float = REFERENCE_STEP) -> float:
    """β = α̃ / w = 1 / (ω₀ h)²: the mass-free XPBD compliance of one substep h (0 = rigid)."""
    s = float(stiffness)
    if s >= 1.0:
        return 0.0
    if s <= 0.0:
        return math.inf
    return 1.0 / (spring_omega(s, step) * h) ** 2


def damping_per_substep(damping: float, h: float, step: float = REFERENCE_STEP,
                        stiffness: float = 0.0) -> float:
    """Fraction of the non-rigid velocity removed in one substep of length h: the material's
    ``damping`` (per reference step) and the goal springs' own damping, rate
    2 ζ₀ ω₀ with ζ₀ = ``GOAL_DAMPING_RATIO`` (see the module docstring). Exact exponentials, so
    the same at any h."""
    s = float(stiffness)
    spring = 2.0 * GOAL_DAMPING_RATIO * spring_omega(s, step) if 0.0 < s < 1.0 else 0.0
    return 1.0 - (1.0 - float(damping)) ** (h / step) * math.exp(-spring * h)


@dataclass(frozen=True)
class Material:
    """Per-object material. See the module docstring for what the numbers mean.

    Parameters
    ----------
    stiffness : float in [0, 1]
        0.005 is a soft body, 1 a rigid one (whole-body rigid projection).
    damping : float in [0, 1)
        Non-rigid velocity removed per reference step (1/300 s for a body of 10 cm radius of
        gyration, ∝ √size; PBD 2007 damping: rigid motion survives).
    bounce : float in [0, 1]
        Restitution of contacts (ground and particle–particle, averaged with the other side).
    static_friction, dynamic_friction : float >= 0
        Coulomb coefficients; the contact uses the mean of both sides.
    self_collision : bool
        Contacts between non-neighbouring particles of the same body. Has no effect at
        stiffness 1 (a rigid body cannot touch itself).
    plastic_yield : float >= 0
        Strain (dimensionless: 0.05 = 5 %) of a cluster beyond which it flows and its rest shape
        changes for good; 0 = elastic (the default, and plasticity is neither compiled nor run).
    plastic_creep : float in [0, 1]
        How fast strain beyond the yield becomes permanent: the fraction per reference step T
        (exact exponentials, so the same at any substeps); 1 makes it permanent at once.
    plastic_max : float > 0
        The largest permanent strain; at least ``plastic_yield``.
    break_strain : float >= 0
        Strain of a graph edge (change of its length over its rest length) at which it breaks
        for good; 0 = never (the default, and fracture is neither compiled nor run).
    """

    stiffness: float = D.STIFFNESS
    damping: float = D.DAMPING
    bounce: float = D.BOUNCE
    static_friction: float = D.STATIC_FRICTION
    dynamic_friction: float = 0.4
    self_collision: bool = D.SELF_COLLISION
    plastic_yield: float = D.PLASTIC_YIELD
    plastic_creep: float = D.PLASTIC_CREEP
    plastic_max: float = D.PLASTIC_MAX
    break_strain: float = D.BREAK_STRAIN

    def __post_init__(self) -> None:
        w = "material"
        object.__setattr__(self, "stiffness", V.in_range("stiffness", self.stiffness, 0.0, 1.0, w,
                                                         "0.005 is soft, 1 is rigid"))
        d = V.in_range("damping", self.damping, 0.0, 1.0, w)
        if d >= 1.0:
            raise InputError(f"{w}: damping = {self.damping!r} must be < 1; use e.g. 0.9")
        object.__setattr__(self, "damping", d)
        object.__setattr__(self, "bounce", V.in_range("bounce", self.bounce, 0.0, 1.0, w))
        object.__setattr__(self, "static_friction",
                           V.non_negative("static_friction", self.static_friction, "", w))
        object.__setattr__(self, "dynamic_friction",
                           V.non_negative("dynamic_friction", self.dynamic_friction, "", w))
        if not isinstance(self.self_collision, bool):
            raise InputError(f"{w}: self_collision = {self.self_collision!r} must be True or False")
        object.__setattr__(self, "plastic_yield", V.non_negative(
            "plastic_yield", self.plastic_yield, "", w, "0 is elastic; 0.05 flows beyond 5 % strain"))
        object.__setattr__(self, "plastic_creep", V.in_range(
            "plastic_creep", self.plastic_creep, 0.0, 1.0, w, "1 makes strain beyond the yield permanent at once"))
        object.__setattr__(self, "plastic_max", V.non_negative("plastic_max", self.plastic_max, "", w))
        if self.plastic_yield > 0.0 and self.plastic_max < self.plastic_yield:
            raise InputError(
                f"{w}: plastic_max = {self.plastic_max!r} is below plastic_yield = {self.plastic_yield!r}; "
                f"the largest permanent strain must be at least the yield (e.g. plastic_max = "
                f"{max(2.0 * self.plastic_yield, D.PLASTIC_MAX):g})")
        object.__setattr__(self, "break_strain", V.non_negative(
            "break_strain", self.break_strain, "", w, "0 never breaks; 0.1 breaks an edge stretched 10 %"))

    @property
    def rigid(self) -> bool:
        return self.stiffness >= 1.0

    @property
    def plastic(self) -> bool:
        """Whether the rest shape can flow (a rigid body cannot deform, so it never flows)."""
        return self.plastic_yield > 0.0 and self.plastic_creep > 0.0 and not self.rigid

    @property
    def breakable(self) -> bool:
        return self.break_strain > 0.0


@dataclass(frozen=True)
class Ground:
    """Infinite ground plane {x : n·x = height} with its own friction and bounce.

    ``normal`` defaults to +z (Blender's up); another unit normal gives a tilted ground.
    """

    height: float = D.GROUND_HEIGHT
    static_friction: float = 0.6
    dynamic_friction: float = 0.5
    bounce: float = 0.0
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        w = "ground"
        object.__setattr__(self, "height", V.number("height", self.height, w))
        object.__setattr__(self, "static_friction",
                           V.non_negative("static_friction", self.static_friction, "", w))
        object.__setattr__(self, "dynamic_friction",
                           V.non_negative("dynamic_friction", self.dynamic_friction, "", w))
        object.__setattr__(self, "bounce", V.in_range("bounce", self.bounce, 0.0, 1.0, w))
        try:
            n = tuple(V.number(f"normal[{k}]", c, w) for k, c in enumerate(self.normal))
        except TypeError:
            raise InputError(f"{w}: normal = {self.normal!r} must be three numbers") from None
        length = math.sqrt(sum(c * c for c in n))
        if len(n) != 3 or length < 1e-9:
            raise InputError(f"{w}: normal = {self.normal!r} must be a non-zero 3-vector")
        object.__setattr__(self, "normal", tuple(c / length for c in n))


@dataclass(frozen=True)
class SolverSettings:
    """Time stepping: one frame = ``substeps`` substeps of ``iterations`` solver iterations.

    Prefer substeps over iterations (Macklin et al. 2019, "Small Steps in Physics Simulation").
    The defaults (12 × 1 at 24 fps: h = 1/288 s) stop a body hitting the ground or another body
    at 20 m/s (contacts are speculative over the substep's motion, see :mod:`.contacts`).

    ``max_speed`` (m/s) is the stability guard's runaway threshold; ``max_rotation`` (rad) the
    clamp on |ω|·h per substep; ``contact_capacity`` the contacts kept per particle.
    """

    fps: float = 24.0
    substeps: int = D.SUBSTEPS
    iterations: int = D.ITERATIONS
    gravity: tuple[float, float, float] = D.GRAVITY
    max_speed: float = 500.0
    max_rotation: float = 0.5
    contact_capacity: int = 16
    rotation_iterations: int = 4

    def __post_init__(self) -> None:
        w = "solver"
        object.__setattr__(self, "fps", V.positive("fps", self.fps, "frames per second", w))
        object.__setattr__(self, "substeps", V.positive_int("substeps", self.substeps, w))
        object.__setattr__(self, "iterations", V.positive_int("iterations", self.iterations, w))
        try:
            g = tuple(V.number(f"gravity[{k}]", c, w) for k, c in enumerate(self.gravity))
        except TypeError:
            raise InputError(f"{w}: gravity = {self.gravity!r} must be three numbers") from None
        if len(g) != 3:
            raise InputError(f"{w}: gravity = {self.gravity!r} must have 3 components (m/s²)")
        object.__setattr__(self, "gravity", g)
        object.__setattr__(self, "max_speed", V.positive("max_speed", self.max_speed, "m/s", w))
        object.__setattr__(self, "max_rotation",
                           V.positive("max_rotation", self.max_rotation, "rad per substep", w))
        object.__setattr__(self, "contact_capacity",
                           V.positive_int("contact_capacity", self.contact_capacity, w))
        object.__setattr__(self, "rotation_iterations",
                           V.positive_int("rotation_iterations", self.rotation_iterations, w))

    @property
    def frame_time(self) -> float:
        return 1.0 / self.fps

    @property
    def substep_time(self) -> float:
        return 1.0 / (self.fps * self.substeps)
