"""``report.png``: log-log error against time per frame, Pareto front highlighted and labelled.

Grey dots are the grid's runs, blue squares the extension's (the runs after no grid setting was
within the tolerance), the green star the recommendation; the tolerance is a horizontal line,
the cost cap a vertical one, and the report's conclusion is written under the plot.

Uses matplotlib when it is installed (the command line, CI). Inside Blender, which ships no
matplotlib, :func:`write_plot` falls back to :mod:`opd_core.report.raster`, a small numpy
rasteriser with a built-in bitmap font, so the panel can always show the plot.
"""

from __future__ import annotations

import textwrap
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
    *,
    extension: Sequence[bool] | None = None,
    recommended: int | None = None,
    max_seconds_per_frame: float | None = None,
    conclusion: str | None = None,
) -> Path:
    """Write the error-against-time plot to ``path`` (PNG) and return it.

    Parameters
    ----------
    times : (R,) seconds per frame of each run
    errors : (R,) worst-frame RMS error of each run, %
    labels : (R,) the runs' labels
    front : indices of the Pareto front, fastest first
    title : str
    tolerance_pct, reference_error_pct : float, optional
        Drawn as horizontal lines.
    extension : (R,) bool, optional
        Runs of the extension (drawn as squares).
    recommended : int, optional
        Index of the recommended run (a star).
    max_seconds_per_frame : float, optional
        The cost cap (a vertical line).
    conclusion : str, optional
        The report's last line, written under the plot.
    """
    t = np.asarray(times, dtype=np.float64)
    e = np.asarray(errors, dtype=np.float64)
    ext = np.zeros(t.shape[0], bool) if extension is None else np.asarray(extension, bool)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        from .raster import write_plot_png

        return write_plot_png(path, t, e, list(labels), list(front), title, tolerance_pct,
                              reference_error_pct, extension=ext, recommended=recommended,
                              max_seconds_per_frame=max_seconds_per_frame)

    finite = np.isfinite(e) & (e > 0) & np.isfinite(t) & (t > 0)
    fig, ax = plt.subplots(figsize=(7.0, 5.6), dpi=110)
    grid_pts = finite & ~ext
    ax.loglog(t[grid_pts], e[grid_pts], "o", color="0.6", label="swept settings")
    if (finite & ext).any():
        ax.loglog(t[finite & ext], e[finite & ext], "s", color="tab:blue", mfc="none",
                  label="extension (none of the sweep within the tolerance)")
        for k in np.flatnonzero(finite & ext):
            if k not in front:
                ax.annotate(labels[k], (t[k], e[k]), textcoords="offset points", xytext=(5, -10),
                            fontsize=7, color="tab:blue")
    fr = [k for k in front if finite[k]]
    if fr:
        ax.loglog(t[fr], e[fr], "-o", color="tab:red", label="Pareto front")
        for k in fr:
            ax.annotate(labels[k], (t[k], e[k]), textcoords="offset points", xytext=(5, 5),
                        fontsize=8, color="tab:red")
    if recommended is not None and finite[recommended]:
        ax.loglog([t[recommended]], [e[recommended]], "*", color="tab:green", ms=16,
                  label=f"recommended: {labels[recommended]}")
    if tolerance_pct is not None:
        ax.axhline(tolerance_pct, color="tab:green", ls="--", lw=1, label=f"tolerance {tolerance_pct:g} %")
    if max_seconds_per_frame is not None:
        ax.axvline(max_seconds_per_frame, color="tab:orange", ls="--", lw=1,
                   label=f"cap {max_seconds_per_frame:g} s per frame")
    if reference_error_pct is not None and reference_error_pct > 0:
        ax.axhline(reference_error_pct, color="0.3", ls=":", lw=1,
                   label=f"reference's own error {reference_error_pct:.2g} %")
    ax.set_xlabel("solver + skinning wall time per frame (s, JIT excluded)")
    ax.set_ylabel("RMS vertex error, worst frame (% of bbox diagonal)")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    if conclusion:
        fig.text(0.01, 0.01, "\n".join(textwrap.wrap(conclusion, 110)), fontsize=7, va="bottom")
    fig.tight_layout(rect=(0, 0.06 if conclusion else 0, 1, 1))
    fig.savefig(path)
    plt.close(fig)
    return path
