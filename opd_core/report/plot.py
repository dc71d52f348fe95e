"""``report.png``: log-log error against run time, Pareto front highlighted and labelled.

Uses matplotlib when it is installed (the command line, CI). Inside Blender, which ships no
matplotlib, :func:`write_plot` falls back to :mod:`opd_core.report.raster`, a small numpy
rasteriser with a built-in bitmap font, so the panel can always show the plot.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np


def write_plot(
    path: Path,
    times: Sequence[float],
    errors: Sequence[float],
    labels: Sequence[str],
    front: Sequence[int],
    title: str,
    tolerance_pct: float | None = None,
    reference_error_pct: float | None = None,
) -> Path:
    """Write the error-against-time plot to ``path`` (PNG) and return it."""
    t = np.asarray(times, dtype=np.float64)
    e = np.asarray(errors, dtype=np.float64)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        from .raster import write_plot_png

        return write_plot_png(path, t, e, list(labels), list(front), title, tolerance_pct,
                              reference_error_pct)

    finite = np.isfinite(e) & (e > 0) & np.isfinite(t) & (t > 0)
    fig, ax = plt.subplots(figsize=(7.0, 5.0), dpi=110)
    ax.loglog(t[finite], e[finite], "o", color="0.6", label="tested settings")
    fr = [k for k in front if finite[k]]
    if fr:
        ax.loglog(t[fr], e[fr], "-o", color="tab:red", label="Pareto front")
        for k in fr:
            ax.annotate(labels[k], (t[k], e[k]), textcoords="offset points", xytext=(5, 5),
                        fontsize=8, color="tab:red")
    if tolerance_pct is not None:
        ax.axhline(tolerance_pct, color="tab:green", ls="--", lw=1, label=f"tolerance {tolerance_pct:g} %")
    if reference_error_pct is not None and reference_error_pct > 0:
        ax.axhline(reference_error_pct, color="0.3", ls=":", lw=1,
                   label=f"reference's own error {reference_error_pct:.2g} %")
    ax.set_xlabel("solver + skinning wall time (s, JIT excluded)")
    ax.set_ylabel("RMS vertex error, worst frame (% of bbox diagonal)")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
