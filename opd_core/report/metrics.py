"""Error of a run against the reference, and the Pareto front of error against time.

Vertex errors are measured on the *skinned output* (what the user sees), per body, as a
percentage of that body's rest bounding-box diagonal, so they mean the same at 1 mm and 1 km.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class VertexErrorAccumulator:
    """Running RMS/max vertex error of one body over frames, fed one frame at a time.

    Parameters
    ----------
    diagonal : float
        Rest bounding-box diagonal of the body, metres (> 0).
    """

    diagonal: float
    worst_rms: float = 0.0
    worst_max: float = 0.0
    last_rms: float = 0.0
    last_max: float = 0.0
    frames: int = 0

    def add(self, positions: np.ndarray, reference: np.ndarray) -> None:
        """Add one frame: ``positions`` and ``reference`` are (V, 3) in the same coordinates."""
        d = np.linalg.norm(np.asarray(positions, np.float64) - np.asarray(reference, np.float64), axis=1)
        rms = float(np.sqrt(np.mean(d * d))) / self.diagonal * 100.0
        mx = float(d.max()) / self.diagonal * 100.0
        if not (np.isfinite(rms) and np.isfinite(mx)):
            rms = mx = float("inf")
        self.last_rms, self.last_max = rms, mx
        self.worst_rms = max(self.worst_rms, rms)
        self.worst_max = max(self.worst_max, mx)
        self.frames += 1

    def as_dict(self) -> dict[str, float]:
        return {
            "rms_last_pct": self.last_rms,
            "max_last_pct": self.last_max,
            "rms_worst_pct": self.worst_rms,
            "max_worst_pct": self.worst_max,
        }


def combine_bodies(per_body: list[dict[str, float]]) -> dict[str, float]:
    """The report's headline error of a run: the worst body for each metric."""
    keys = ("rms_last_pct", "max_last_pct", "rms_worst_pct", "max_worst_pct")
    return {k: max(b[k] for b in per_body) for k in keys}


def pareto_front(times: np.ndarray, errors: np.ndarray) -> np.ndarray:
    """Indices of the runs no other run beats in both time and error, fastest first.

    Parameters
    ----------
    times, errors : (R,) arrays
        Wall time (s) and error (%) of each run. Non-finite errors never enter the front.
    """
    times = np.asarray(times, dtype=np.float64)
    errors = np.asarray(errors, dtype=np.float64)
    order = np.lexsort((errors, times))
    front: list[int] = []
    best = np.inf
    for k in order:
        if np.isfinite(errors[k]) and errors[k] < best:
            front.append(int(k))
            best = errors[k]
    return np.asarray(front, dtype=np.int64)


def observed_order(substeps: np.ndarray, errors: np.ndarray) -> float:
    """Least-squares slope of log(error) against log(1/substeps): ~1 for a first-order method.

    Returns NaN when fewer than two finite positive errors are given.
    """
    s = np.asarray(substeps, dtype=np.float64)
    e = np.asarray(errors, dtype=np.float64)
    keep = np.isfinite(e) & (e > 0)
    if keep.sum() < 2:
        return float("nan")
    slope = np.polyfit(np.log(1.0 / s[keep]), np.log(e[keep]), 1)[0]
    return float(slope)
