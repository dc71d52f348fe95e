"""Generator settings, and how the ones left unset follow from the mesh size.

The names and meanings are the seed project's (``max_radius``, ``num_candidate_centers``,
``max_distance_neighbors``, ``max_num_neighbors``). No length is an absolute constant: every
default is a multiple of the particle spacing d, which follows from the mesh's own volume (and
the area of its open sheets) and the particle count, so a 1 cm mesh and a 100 m mesh give the
same graph up to scale.

Spacing model: a volume V and open-sheet area A hold N ≈ V/d³ + A/d² particles.

==========================  ==============================================================
setting                     when unset
==========================  ==============================================================
``num_candidate_centers``   1500; or V/d³ + A/d² with d = ``max_radius`` / 1.25 when only
                            ``max_radius`` is given
``max_radius``              1.25 d
``max_distance_neighbors``  (1.75 / 0.90) × 1.25 d ≈ 2.43 d (the seed's ratio to max_radius)
``max_num_neighbors``       9
==========================  ==============================================================
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from .. import defaults, validate

#: Particles when neither ``num_candidate_centers`` nor ``max_radius`` is given (the seed's value).
DEFAULT_CANDIDATES = 1500
#: Edges per particle when ``max_num_neighbors`` is unset (the seed's suggested 9).
DEFAULT_MAX_NEIGHBORS = 9
#: Default ``max_radius`` in units of the spacing d. A centroidal Voronoi cell of volume d³
#: fits an ellipsoid of semi-axes ≈ 0.65 d; 1.25 d leaves room for elongated cells in thin parts.
MAX_RADIUS_PER_SPACING = 1.25
#: Default ``max_distance_neighbors`` / ``max_radius``: the seed's 1.75 / 0.90.
NEIGHBOR_DISTANCE_PER_RADIUS = 1.75 / 0.90


@dataclass(frozen=True)
class GeneratorSettings:
    """What the mesh → ellipsoid-graph generator may be told; ``None`` = derive from the mesh.

    Parameters
    ----------
    max_radius : float or None
        Largest ellipsoid semi-axis, metres. Alone, it also sets the particle count; about the
        mesh's size or larger, it gives the coarsest graph that fits (down to one particle for
        the whole solid) and a warning.
    num_candidate_centers : int or None
        How many candidate centres are sampled in the volume (and on open sheets); about the
        number of particles made.
    max_distance_neighbors : float or None
        Largest centre distance of a graph edge, metres.
    max_num_neighbors : int or None
        Most edges per particle.
    seed : int
        Random seed; the same mesh, settings and seed give bit-identical graphs.
    density : float
        kg/m³; each particle's mass is density × its ellipsoid volume.
    """

    max_radius: float | None = None
    num_candidate_centers: int | None = None
    max_distance_neighbors: float | None = None
    max_num_neighbors: int | None = None
    seed: int = 0
    density: float = defaults.DENSITY

    def __post_init__(self) -> None:
        fix_unset = "or leave it unset to derive it from the mesh size"
        if self.max_radius is not None:
            object.__setattr__(self, "max_radius", validate.positive(
                "max_radius", self.max_radius, "metres", fix=f"give a positive radius {fix_unset}"))
        if self.num_candidate_centers is not None:
            object.__setattr__(self, "num_candidate_centers", validate.positive_int(
                "num_candidate_centers", self.num_candidate_centers,
                fix=f"give a whole number of at least 1 {fix_unset}"))
        if self.max_distance_neighbors is not None:
            object.__setattr__(self, "max_distance_neighbors", validate.positive(
                "max_distance_neighbors", self.max_distance_neighbors, "metres",
                fix=f"give a positive distance {fix_unset}"))
        if self.max_num_neighbors is not None:
            object.__setattr__(self, "max_num_neighbors", validate.positive_int(
                "max_num_neighbors", self.max_num_neighbors,
                fix=f"give a whole number of at least 1 {fix_unset}"))
        seed = validate.integer("seed", self.seed)
        if seed < 0 or seed >= 2**63:
            from ..errors import InputError

            raise InputError(f"seed = {self.seed!r} must be in 0..2**63-1; give a non-negative integer")
        object.__setattr__(self, "seed", seed)
        object.__setattr__(self, "density", validate.positive(
            "density", self.density, "kg/m³", fix="give a positive density such as 1000 (water)"))

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class ResolvedSettings:
    """Every setting with a value, in the generator's normalised frame (mesh scale = 1).

    ``spacing`` is the particle spacing d; ``n_volume`` and ``n_sheet`` split the particle
    budget between the solid volume and the open sheets.
    """

    spacing: float
    max_radius: float
    max_distance_neighbors: float
    max_num_neighbors: int
    n_volume: int
    n_sheet: int
    seed: int
    density: float


def spacing_for_count(volume: float, sheet_area: float, count: int) -> float:
    """Spacing d with volume/d³ + sheet_area/d² = count (bisection on a monotone function)."""
    if volume <= 0.0 and sheet_area <= 0.0:
        raise ValueError("no volume and no area")
    lo, hi = 1e-12, 1e12
    for _ in range(200):
        mid = (lo * hi) ** 0.5
        n = volume / mid**3 + sheet_area / mid**2
        if n > count:
            lo = mid
        else:
            hi = mid
    return (lo * hi) ** 0.5
