"""Which solver settings a quality report sweeps, and the reference it measures them against.

The sweep is the full grid substeps ∈ {1, 2, 4, …, S} × iterations ∈ {1, 2, 4, …, I}. The grid
contains the equal-cost diagonals (n substeps × 1 iteration against 1 substep × n iterations,
and every other split of the same product): :func:`equal_cost_groups` names them so the report
can compare where a fixed budget is best spent (Macklin et al. 2019, "Small Steps in Physics
Simulation", predict substeps win).

The reference runs ``REFERENCE_FACTOR`` times more substeps than the finest tested setting, and
is itself checked against a run twice as fine again; the difference of those two is the
reference's own error (see :mod:`opd_core.report.metrics`).
"""

from __future__ import annotations

from dataclasses import dataclass

#: The reference uses this many times the finest tested substep count.
REFERENCE_FACTOR = 4


@dataclass(frozen=True, order=True)
class SolverSetting:
    """One point of the sweep: ``substeps`` per frame, ``iterations`` per substep."""

    substeps: int
    iterations: int

    @property
    def cost_per_frame(self) -> int:
        """Cluster solves per particle per frame: substeps × iterations."""
        return self.substeps * self.iterations

    @property
    def label(self) -> str:
        return f"{self.substeps}s×{self.iterations}i"


def powers_of_two(limit: int) -> list[int]:
    """1, 2, 4, … up to and including the largest power of two <= ``limit``."""
    out = [1]
    while out[-1] * 2 <= limit:
        out.append(out[-1] * 2)
    return out


def sweep_settings(max_substeps: int, max_iterations: int) -> list[SolverSetting]:
    """The grid of tested settings, cheapest first (ties: fewer substeps first)."""
    grid = [
        SolverSetting(s, i) for s in powers_of_two(max_substeps) for i in powers_of_two(max_iterations)
    ]
    return sorted(grid, key=lambda st: (st.cost_per_frame, st.substeps, st.iterations))


#: The reference resolves the stiffest goal spring: ω₀·h ≤ this (XPBD integrates the springs
#: implicitly, which damps them by an h-dependent amount until ω₀·h ≪ 1).
REFERENCE_OMEGA_H = 0.1
#: Upper bound on the reference's substeps; a stiffer scene is reported as not converged.
MAX_REFERENCE_SUBSTEPS = 2048


def reference_settings(
    tested: list[SolverSetting], fps: float = 24.0, max_spring_omega: float = 0.0
) -> tuple[SolverSetting, SolverSetting]:
    """(reference, check): the reference and the run twice as fine that measures its error.

    The reference takes ``REFERENCE_FACTOR`` × the finest tested substeps, or more — the next
    power of two with ω₀·h ≤ ``REFERENCE_OMEGA_H`` for the scene's stiffest soft material (up to
    ``MAX_REFERENCE_SUBSTEPS``): measured on the bunny at stiffness 0.5 (ω₀ = 419 rad/s), runs
    converge at first order only once ω₀·h < 0.3, so a coarser reference is itself far off.
    """
    finest_s = max(st.substeps for st in tested)
    finest_i = max(st.iterations for st in tested)
    substeps = finest_s * REFERENCE_FACTOR
    if max_spring_omega > 0.0:
        needed = max_spring_omega / (REFERENCE_OMEGA_H * fps)
        while substeps < needed and substeps * 2 <= MAX_REFERENCE_SUBSTEPS:
            substeps *= 2
    reference = SolverSetting(substeps, finest_i)
    check = SolverSetting(reference.substeps * 2, finest_i)
    return reference, check


def equal_cost_groups(tested: list[SolverSetting]) -> dict[int, list[SolverSetting]]:
    """cost → settings of that cost, for every cost reached by two or more settings."""
    groups: dict[int, list[SolverSetting]] = {}
    for st in tested:
        groups.setdefault(st.cost_per_frame, []).append(st)
    return {cost: sorted(sts) for cost, sts in sorted(groups.items()) if len(sts) > 1}
