"""The quality report: error against run time over a sweep of solver settings.

``run_report(scene, out_dir)`` does, in order:

1. prepares the scene once (graphs, skinning weights) so every run simulates the same particles;
2. runs the reference (``REFERENCE_FACTOR`` × the finest tested substeps, or more so that it
   resolves the stiffest goal spring, see :func:`.grid.reference_settings`) and a check twice as
   fine; their difference is the reference's own error. If it is above a quarter of the
   tolerance, the check becomes the reference and a run twice as fine its check (up to
   ``REFERENCE_REFINEMENTS`` times: at first order each halves the own error); if it still is,
   the reference has not converged and the report says so instead of ranking errors it
   cannot resolve;
3. runs every tested setting (in parallel: local processes or a Dask cluster), each repeated
   ``repeats`` times for its wall time (minimum taken, JIT excluded), and compares its skinned
   vertices with the reference's frame by frame;
4. writes ``report.json``, ``report.csv`` and ``report.png`` atomically, and recommends the
   cheapest setting whose worst-frame RMS error is within the tolerance.
"""

from __future__ import annotations

import csv
import io
import json
import os
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .. import __version__, defaults
from ..errors import InputError
from ..validate import positive, positive_int
from .executor import run_tasks
from .grid import (MAX_REFERENCE_SUBSTEPS, SolverSetting, equal_cost_groups, reference_settings,
                   sweep_settings)
from .metrics import combine_bodies, observed_order, pareto_front
from .plot import write_plot
from .runner import PreparedScene, prepare_scene, run_setting


#: Times an unconverged reference is made twice as fine before the report gives up on it
#: (three: scenes with friction after an impact converge more slowly than first order at fine
#: substeps, and ``bunny_drop`` needs its reference at 2048 substeps, checked at 4096; each
#: refinement costs one run twice as fine, and only scenes that need it pay).
REFERENCE_REFINEMENTS = 3


@dataclass(frozen=True)
class ReportSettings:
    """What a quality report sweeps.

    Parameters
    ----------
    frames : int or None
        Frames to simulate (None = the scene's frame range).
    tolerance_pct : float
        Error tolerance in % of the body's bounding-box diagonal (``--tolerance 0.01`` on the
        command line is a fraction: 0.01 = 1 %).
    max_substeps, max_iterations : int
        Largest substeps/iterations tested (powers of two from 1).
    repeats : int
        Timed repeats per setting; the minimum is reported.
    workers : int or None
        Local worker processes (None = one per core).
    scheduler : str or None
        Dask scheduler address; runs the sweep on that cluster instead.
    """

    frames: int | None = None
    tolerance_pct: float = defaults.REPORT_TOLERANCE_PCT
    max_substeps: int = defaults.REPORT_MAX_SUBSTEPS
    max_iterations: int = defaults.REPORT_MAX_ITERATIONS
    repeats: int = 3
    workers: int | None = None
    scheduler: str | None = None

    def __post_init__(self) -> None:
        if self.frames is not None:
            positive_int("frames", self.frames)
        positive("tolerance", self.tolerance_pct, "% of bbox diagonal")
        positive_int("max_substeps", self.max_substeps)
        positive_int("max_iterations", self.max_iterations)
        positive_int("repeats", self.repeats)
        if self.workers is not None:
            positive_int("workers", self.workers)


@dataclass
class ReportResult:
    rows: list[dict[str, Any]]
    reference: dict[str, Any]
    recommendation: dict[str, Any] | None
    converged: bool
    paths: dict[str, Path] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)


def run_report(
    scene: Any,
    out_dir: str | os.PathLike[str],
    settings: ReportSettings | None = None,
    progress: Callable[[str], None] | None = None,
) -> ReportResult:
    """Sweep solver settings on ``scene`` and write the report into ``out_dir``."""
    settings = settings or ReportSettings()
    say = progress or (lambda msg: None)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"report output {str(out)!r} is a file; give a folder")

    prepared = prepare_scene(scene, settings.frames)
    tested = sweep_settings(settings.max_substeps, settings.max_iterations)
    reference, check = reference_settings(tested, prepared.fps, prepared.max_spring_omega)
    say(f"reference {reference.label} and check {check.label}, {prepared.frames} frames, "
        f"{prepared.particle_count} particles")

    ref_runs = run_tasks(
        run_setting,
        [(prepared, reference, None, 1, True), (prepared, check, None, 1, True)],
        workers=settings.workers, scheduler=settings.scheduler,
    )
    ref_frames, check_frames = ref_runs[0].frames, ref_runs[1].frames
    for refinement in range(REFERENCE_REFINEMENTS + 1):
        ref_self = run_setting_errors(prepared, check_frames, ref_frames)
        ref_error_pct = ref_self["rms_worst_pct"]
        converged = bool(np.isfinite(ref_error_pct) and ref_error_pct <= settings.tolerance_pct / 4)
        say(f"reference's own error {ref_error_pct:.3g} % ({'converged' if converged else 'NOT converged'})")
        # (the check becomes the next reference, which MAX_REFERENCE_SUBSTEPS caps)
        if converged or refinement == REFERENCE_REFINEMENTS or check.substeps > MAX_REFERENCE_SUBSTEPS:
            break
        # the check becomes the reference, checked by a run twice as fine again
        reference, check = check, SolverSetting(check.substeps * 2, check.iterations)
        say(f"refining: reference {reference.label} and check {check.label}")
        ref_frames = check_frames
        check_frames = run_tasks(run_setting, [(prepared, check, None, 1, True)],
                                 workers=settings.workers, scheduler=settings.scheduler)[0].frames

    def done(k: int, res: Any) -> None:
        say(f"  {tested[k].label}: {res.seconds:.3g} s, worst RMS {res.errors['rms_worst_pct']:.3g} %")

    runs = run_tasks(
        run_setting,
        [(prepared, st, ref_frames, settings.repeats, False) for st in tested],
        workers=settings.workers, scheduler=settings.scheduler, on_done=done,
    )
    rows = []
    for st, res in zip(tested, runs):
        rows.append({
            "label": st.label,
            "substeps": st.substeps,
            "iterations": st.iterations,
            "seconds": res.seconds,
            "cost": prepared.particle_count * st.substeps * st.iterations * prepared.frames,
            **res.errors,
            "shape_residual": res.shape_residual,
            "max_penetration_rel": res.max_penetration_rel,
            "energy_drift_rel": res.energy_drift_rel,
            "guard_events": res.guard_events,
            "finite": res.finite,
        })
    times = np.array([r["seconds"] for r in rows])
    errs = np.array([r["rms_worst_pct"] for r in rows])
    front = pareto_front(times, errs)
    for k, r in enumerate(rows):
        r["pareto"] = bool(k in set(front.tolist()))
        r["resolvable"] = bool(converged and r["rms_worst_pct"] >= 2 * ref_error_pct)

    recommendation = None
    if converged:
        ok = [r for r in rows if r["finite"] and r["rms_worst_pct"] <= settings.tolerance_pct]
        if ok:
            best = min(ok, key=lambda r: (r["cost"], r["seconds"]))
            recommendation = {k: best[k] for k in ("label", "substeps", "iterations", "seconds",
                                                   "rms_worst_pct")}
    one_iter = [r for r in rows if r["iterations"] == 1]
    order = observed_order(np.array([r["substeps"] for r in one_iter]),
                           np.array([r["rms_worst_pct"] for r in one_iter]))
    ref_info = {
        "label": reference.label, "substeps": reference.substeps, "iterations": reference.iterations,
        "check_label": check.label, "max_spring_omega": prepared.max_spring_omega,
        "omega_h": prepared.max_spring_omega / (prepared.fps * reference.substeps), "own_error_rms_worst_pct": ref_error_pct,
        "own_error": ref_self, "converged": converged,
    }
    summary = {
        "opd_version": __version__,
        "scene": prepared.name,
        "frames": prepared.frames,
        "fps": prepared.fps,
        "particles": prepared.particle_count,
        "vertices": prepared.vertex_count,
        "tolerance_pct": settings.tolerance_pct,
        "observed_order_in_substeps": order,
        "equal_cost_groups": {str(c): [s.label for s in g] for c, g in equal_cost_groups(tested).items()},
        "settings": asdict(settings),
        "created_unix": time.time(),
    }
    result = ReportResult(rows=rows, reference=ref_info, recommendation=recommendation,
                          converged=converged, summary=summary)
    result.paths = write_report(out, result, front)
    return result


def run_setting_errors(prepared: PreparedScene, frames: list[list[np.ndarray]],
                       reference: list[list[np.ndarray]]) -> dict[str, float]:
    """Errors of one run's frames against the reference's (both per frame, per body)."""
    from .metrics import VertexErrorAccumulator

    accs = [VertexErrorAccumulator(d) for d in prepared.diagonals]
    for frame, ref in zip(frames, reference):
        for acc, pos, rpos in zip(accs, frame, ref):
            acc.add(pos, rpos)
    return combine_bodies([a.as_dict() for a in accs])


def _atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)


CSV_COLUMNS = ("label", "substeps", "iterations", "seconds", "cost", "rms_last_pct", "max_last_pct",
               "rms_worst_pct", "max_worst_pct", "shape_residual", "max_penetration_rel",
               "energy_drift_rel", "finite", "pareto", "resolvable")


def write_report(out: Path, result: ReportResult, front: np.ndarray) -> dict[str, Path]:
    """Write report.json, report.csv and report.png into ``out`` (each atomically)."""
    out.mkdir(parents=True, exist_ok=True)
    doc = {
        "summary": result.summary,
        "reference": result.reference,
        "converged": result.converged,
        "recommendation": result.recommendation,
        "runs": result.rows,
    }
    paths = {"json": out / "report.json", "csv": out / "report.csv", "png": out / "report.png"}
    _atomic_write(paths["json"], json.dumps(doc, indent=2, default=_json_default).encode())
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(CSV_COLUMNS)
    for r in result.rows:
        writer.writerow([r[c] for c in CSV_COLUMNS])
    _atomic_write(paths["csv"], buf.getvalue().encode())
    title = f"{result.summary['scene']}: error against run time"
    if not result.converged:
        title += " (reference NOT converged)"
    tmp_png = out / "report.png.tmp.png"
    write_plot(tmp_png, [r["seconds"] for r in result.rows], [r["rms_worst_pct"] for r in result.rows],
               [r["label"] for r in result.rows], front.tolist(), title,
               result.summary["tolerance_pct"], result.reference["own_error_rms_worst_pct"])
    os.replace(tmp_png, paths["png"])
    return paths


def _json_default(obj: Any) -> Any:
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def format_table(result: ReportResult) -> str:
    """The report as a fixed-width text table (terminal and Blender panel)."""
    lines = [f"{'setting':>10} {'time s':>9} {'RMS last %':>11} {'RMS worst %':>12} "
             f"{'max worst %':>12} {'pareto':>6}"]
    for r in result.rows:
        lines.append(f"{r['label']:>10} {r['seconds']:9.3g} {r['rms_last_pct']:11.3g} "
                     f"{r['rms_worst_pct']:12.3g} {r['max_worst_pct']:12.3g} "
                     f"{'*' if r['pareto'] else '':>6}")
    ref = result.reference
    lines.append(f"reference {ref['label']} (checked against {ref['check_label']}): own error "
                 f"{ref['own_error_rms_worst_pct']:.3g} %"
                 + ("" if result.converged else " -- NOT converged: errors above are not meaningful"))
    if result.recommendation:
        rec = result.recommendation
        lines.append(f"recommended: {rec['substeps']} substeps × {rec['iterations']} iterations "
                     f"({rec['rms_worst_pct']:.3g} % in {rec['seconds']:.3g} s)")
    elif result.converged:
        lines.append("no tested setting is within the tolerance; raise --tolerance or the sweep limits")
    return "\n".join(lines)
