"""When no swept setting is within the tolerance: which settings the report tries next.

The sweep goes on in rounds from a *frontier* F = (s, i), at first the grid's finest substep
count at the iteration count that did best there:

- A = (2s, i), doubling the substeps: the axis along which runs converge to the reference
  (Macklin et al. 2019, "Small Steps in Physics Simulation");
- B = (s, 2i), more iterations, tried beside A where the time model predicts it cheaper (an
  iteration repeats only the projections; a substep also predicts, finds contacts and
  integrates). It costs the same cluster solves as A and, with two or more workers, no wall
  time: it runs beside A.

A candidate runs only if its predicted time per frame is within the cost cap
(``--max-seconds-per-frame``), it was not measured yet, and, for A, a reference twice as fine
can exist (``MAX_REFERENCE_SUBSTEPS``). The round's lower-error run becomes the frontier. The
rounds end when a run is within the tolerance and the cap, or when no candidate is left; the
reason is kept for the report.

Times are predicted by :class:`TimeModel`, fitted to every run measured so far.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .grid import MAX_REFERENCE_SUBSTEPS, SolverSetting

#: Most iterations the extension tries (beyond a few, more iterations at the same substeps
#: only approach that substep count's own error, which is what the substeps remove).
MAX_EXTENSION_ITERATIONS = 32


@dataclass(frozen=True)
class TimeModel:
    """Seconds per frame of a setting: ``overhead + substeps·(per_substep + iterations·per_iteration)``.

    Attributes
    ----------
    overhead : float
        Seconds per frame that do not depend on the setting (skinning, writing the frame).
    per_substep : float
        Seconds per substep per frame besides the iterations (prediction, contacts, update).
    per_iteration : float
        Seconds per iteration per substep per frame (shape matching and contact projections).
    """

    overhead: float
    per_substep: float
    per_iteration: float

    @classmethod
    def fit(cls, settings: Sequence[SolverSetting], seconds_per_frame: Sequence[float]) -> "TimeModel":
        """Non-negative least squares over the measured runs (non-finite times left out).

        With fewer than three usable runs the coefficients are those of time ∝ cost.
        """
        from scipy.optimize import nnls

        t = np.asarray(seconds_per_frame, dtype=np.float64)
        s = np.array([st.substeps for st in settings], dtype=np.float64)
        i = np.array([st.iterations for st in settings], dtype=np.float64)
        keep = np.isfinite(t) & (t > 0)
        if keep.sum() < 3:
            per_cost = float(np.mean(t[keep] / (s[keep] * i[keep]))) if keep.any() else 0.0
            return cls(0.0, 0.0, per_cost)
        # relative residuals: the slow runs, which decide the cap, must not be drowned by the
        # fast ones' absolute noise
        w = 1.0 / t[keep]
        design = np.column_stack([np.ones(keep.sum()), s[keep], s[keep] * i[keep]]) * w[:, None]
        coef, _ = nnls(design, t[keep] * w)
        return cls(float(coef[0]), float(coef[1]), float(coef[2]))

    def predict(self, setting: SolverSetting) -> float:
        """Predicted seconds per frame of ``setting``."""
        return self.overhead + setting.substeps * (self.per_substep + setting.iterations * self.per_iteration)


@dataclass(frozen=True)
class Round:
    """The settings of one extension round, or why there are none (``stopped``)."""

    settings: tuple[SolverSetting, ...]
    stopped: str | None = None


def next_round(frontier: SolverSetting, measured: set[SolverSetting], model: TimeModel,
               max_seconds_per_frame: float) -> Round:
    """The candidates A (doubling the substeps) and B (more iterations) from ``frontier``.

    Parameters
    ----------
    frontier : SolverSetting
        The finest setting of the extension so far.
    measured : set of SolverSetting
        Settings already run (not run again).
    model : TimeModel
        Predicts each candidate's seconds per frame.
    max_seconds_per_frame : float
        The cost cap, seconds per frame.

    Returns
    -------
    Round
        The candidates to run (A first), or none and the reason the sweep stops.
    """
    a = SolverSetting(frontier.substeps * 2, frontier.iterations)
    b = SolverSetting(frontier.substeps, frontier.iterations * 2)
    out: list[SolverSetting] = []
    why: list[str] = []
    if a.substeps * 2 > MAX_REFERENCE_SUBSTEPS:
        why.append(f"{a.label} would need a reference finer than {MAX_REFERENCE_SUBSTEPS} substeps")
    elif model.predict(a) > max_seconds_per_frame:
        why.append(f"{a.label} would take about {model.predict(a):.3g} s per frame, above the cap "
                   f"of {max_seconds_per_frame:g} s")
    elif a not in measured:
        out.append(a)
    if b.iterations > MAX_EXTENSION_ITERATIONS:
        why.append(f"{b.label} has more than {MAX_EXTENSION_ITERATIONS} iterations")
    elif model.predict(b) > max_seconds_per_frame:
        why.append(f"{b.label} would take about {model.predict(b):.3g} s per frame, above the cap")
    elif b not in measured and (not out or model.predict(b) < model.predict(a)):
        out.append(b)
    if out:
        return Round(tuple(out))
    return Round((), "; ".join(why) if why else f"{a.label} and {b.label} were measured already")


def start_frontier(rows: Sequence[dict]) -> SolverSetting:
    """The grid's finest substep count at the iteration count with the lowest error there
    (ties: fewer iterations)."""
    finest = max(r["substeps"] for r in rows)
    at = [r for r in rows if r["substeps"] == finest]
    best = min(at, key=lambda r: (_error_key(r), r["iterations"]))
    return SolverSetting(best["substeps"], best["iterations"])


def _error_key(row: dict) -> float:
    e = row["rms_worst_pct"]
    return e if row["finite"] and np.isfinite(e) else np.inf


def pick_frontier(candidates: Sequence[dict]) -> SolverSetting:
    """The round's next frontier: its lowest-error run (ties: the first, doubling the substeps)."""
    best = min(range(len(candidates)), key=lambda k: (_error_key(candidates[k]), k))
    r = candidates[best]
    return SolverSetting(r["substeps"], r["iterations"])
