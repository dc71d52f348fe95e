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
4. when no setting is within the tolerance, goes on (:mod:`.extend`): doubling the substeps, and
   more iterations beside them where that is predicted cheaper, until a run is within the
   tolerance or the next would take more than ``max_seconds_per_frame``. Every run is measured
   against the same converged reference, which is made finer first whenever a run would come
   within a factor two of it (its own error checked again), and every earlier run re-measured
   against it;
5. writes ``report.json``, ``report.csv`` and ``report.png`` atomically, and ends in a
   conclusion: the cheapest setting within the tolerance and the cap, with its time per frame,
   or that none within the cap reaches the tolerance and which came closest.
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
from .extend import TimeModel, next_round, pick_frontier, start_frontier
from .grid import (MAX_REFERENCE_SUBSTEPS, SolverSetting, equal_cost_groups, reference_settings,
                   sweep_settings)
from .metrics import observed_order, pareto_front
from .plot import write_plot
from .runner import PreparedScene, RunResult, frame_errors, prepare_scene, run_setting
from .stage_costs import cost_line, measure_stage_costs


#: Times an unconverged reference is made twice as fine before the report gives up on it
#: (three: scenes with friction after an impact converge more slowly than first order at fine
#: substeps, and ``bunny_drop`` needs its reference at 2048 substeps, checked at 4096; each
#: refinement costs one run twice as fine, and only scenes that need it pay).
REFERENCE_REFINEMENTS = 3
#: The reference counts as converged when its own error is at most this fraction of the
#: tolerance: the errors it judges are then resolved to within a quarter of the tolerance.
REFERENCE_OWN_ERROR_FRACTION = 0.25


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
    max_seconds_per_frame : float
        Cost cap, seconds of solver and skinning per frame as the report measures them: when no
        tested setting is within the tolerance the sweep goes on until one is or the next would
        take longer than this; a setting above it is never recommended.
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
    max_seconds_per_frame: float = defaults.REPORT_MAX_SECONDS_PER_FRAME
    repeats: int = 3
    workers: int | None = None
    scheduler: str | None = None

    def __post_init__(self) -> None:
        if self.frames is not None:
            positive_int("frames", self.frames)
        positive("tolerance", self.tolerance_pct, "% of bbox diagonal")
        positive_int("max_substeps", self.max_substeps)
        positive_int("max_iterations", self.max_iterations)
        object.__setattr__(self, "max_seconds_per_frame", positive(
            "max_seconds_per_frame", self.max_seconds_per_frame, "seconds per frame",
            fix=f"give the longest bake time per frame you accept, such as "
                f"{defaults.REPORT_MAX_SECONDS_PER_FRAME:g}"))
        positive_int("repeats", self.repeats)
        if self.workers is not None:
            positive_int("workers", self.workers)


@dataclass
class ReportResult:
    """What a report found.

    Attributes
    ----------
    rows : list of dict
        One per run, the grid's first (``phase`` "grid"), then the extension's ("extension").
    reference : dict
        The reference, its check and its own error.
    recommendation : dict or None
        The cheapest run within the tolerance and the cap (label, substeps, iterations, seconds,
        seconds_per_frame, rms_worst_pct, phase).
    converged : bool
        The reference's own error is within a quarter of the tolerance.
    conclusion : dict
        ``kind`` ("recommended", "none_within_cap" or "not_converged"), ``text`` (the report's
        last line, for the terminal and the panel), ``closest`` (the lowest-error run within
        the cap) and ``over_cap`` (the cheapest run within the tolerance but above the cap).
    """

    rows: list[dict[str, Any]]
    reference: dict[str, Any]
    recommendation: dict[str, Any] | None
    converged: bool
    paths: dict[str, Path] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    conclusion: dict[str, Any] = field(default_factory=dict)
    stage_costs: dict[str, Any] = field(default_factory=dict)


def _cost_setting(rows: list[dict[str, Any]], recommendation: dict[str, Any] | None,
                  conclusion: dict[str, Any], ref: "_Reference") -> SolverSetting:
    """The setting whose stage costs the report shows: the recommended one, else the closest
    within the cap, else the reference."""
    chosen = recommendation or conclusion.get("closest")
    if chosen:
        return SolverSetting(int(chosen["substeps"]), int(chosen["iterations"]))
    return ref.setting


class _Reference:
    """The reference run, the check twice as fine, and the reference's own error."""

    def __init__(self, prepared: PreparedScene, settings: "ReportSettings", reference: SolverSetting,
                 check: SolverSetting, frames: list, check_frames: list) -> None:
        self.prepared, self.settings = prepared, settings
        self.setting, self.check = reference, check
        self.frames, self.check_frames = frames, check_frames
        self.refinements = 0
        self._measure()

    def _measure(self) -> None:
        self.own = frame_errors(self.prepared, self.check_frames, self.frames)
        self.error_pct = self.own["rms_worst_pct"]
        self.converged = bool(np.isfinite(self.error_pct)
                              and self.error_pct <= REFERENCE_OWN_ERROR_FRACTION * self.settings.tolerance_pct)

    @property
    def can_refine(self) -> bool:
        # (the check becomes the next reference, which MAX_REFERENCE_SUBSTEPS caps)
        return self.check.substeps <= MAX_REFERENCE_SUBSTEPS

    def refine(self, say: Callable[[str], None]) -> None:
        """The check becomes the reference, checked by a run twice as fine again."""
        self.setting, self.check = self.check, SolverSetting(self.check.substeps * 2, self.check.iterations)
        say(f"refining: reference {self.setting.label} and check {self.check.label}")
        self.frames = self.check_frames
        self.check_frames = _run(self.prepared, [self.check], 1, self.settings)[0].frames
        self.refinements += 1
        self._measure()
        say(f"reference's own error {self.error_pct:.3g} % ({'converged' if self.converged else 'NOT converged'})")

    def info(self) -> dict[str, Any]:
        p = self.prepared
        return {
            "label": self.setting.label, "substeps": self.setting.substeps,
            "iterations": self.setting.iterations, "check_label": self.check.label,
            "max_spring_omega": p.max_spring_omega,
            "omega_h": p.max_spring_omega / (p.fps * self.setting.substeps),
            "own_error_rms_worst_pct": self.error_pct, "own_error": self.own,
            "converged": self.converged, "refinements": self.refinements,
        }


def _run(prepared: PreparedScene, settings_list: list[SolverSetting], repeats: int,
         settings: "ReportSettings", on_done: Callable[[int, Any], None] | None = None) -> list[RunResult]:
    """Bake each setting (in parallel), keeping its frames; errors are measured here, not in the
    workers, so that a finer reference can measure them again."""
    return run_tasks(run_setting, [(prepared, st, None, repeats, True) for st in settings_list],
                     workers=settings.workers, scheduler=settings.scheduler, on_done=on_done)


class _FrameStore:
    """Each run's skinned frames in a temporary folder (float32, as baked): a finer reference
    re-measures them without the report holding every run in memory."""

    def __init__(self) -> None:
        self._dir = tempfile.TemporaryDirectory(prefix="opd-report-frames-")
        self._bodies: dict[str, int] = {}

    def _path(self, label: str, body: int) -> Path:
        return Path(self._dir.name) / f"{label.replace('×', 'x')}-{body}.npy"  # (ASCII file names)

    def put(self, label: str, frames: list[list[np.ndarray]]) -> None:
        bodies = len(frames[0]) if frames else 0
        for b in range(bodies):
            np.save(self._path(label, b), np.stack([f[b] for f in frames]))
        self._bodies[label] = bodies

    def get(self, label: str) -> list[list[np.ndarray]]:
        per_body = [np.load(self._path(label, b)) for b in range(self._bodies[label])]
        return [[fb[k] for fb in per_body] for k in range(per_body[0].shape[0])] if per_body else []

    def close(self) -> None:
        self._dir.cleanup()


def _row(prepared: PreparedScene, st: SolverSetting, res: RunResult, errors: dict[str, float],
         phase: str) -> dict[str, Any]:
    return {
        "label": st.label,
        "phase": phase,
        "substeps": st.substeps,
        "iterations": st.iterations,
        "seconds": res.seconds,
        "seconds_per_frame": res.seconds / prepared.frames,
        "cost": prepared.particle_count * st.substeps * st.iterations * prepared.frames,
        **errors,
        "shape_residual": res.shape_residual,
        "max_penetration_rel": res.max_penetration_rel,
        "energy_drift_rel": res.energy_drift_rel,
        "guard_events": res.guard_events,
        "finite": res.finite,
    }


def _usable(row: dict[str, Any], settings: "ReportSettings") -> tuple[bool, bool]:
    """(within the tolerance, within the cap) of a run."""
    within_tol = bool(row["finite"] and row["rms_worst_pct"] <= settings.tolerance_pct)
    return within_tol, bool(row["seconds_per_frame"] <= settings.max_seconds_per_frame)


def run_report(
    scene: Any,
    out_dir: str | os.PathLike[str],
    settings: ReportSettings | None = None,
    progress: Callable[[str], None] | None = None,
) -> ReportResult:
    """Sweep solver settings on ``scene``, extend the sweep until a setting is within the
    tolerance or the cost cap, and write the report into ``out_dir``."""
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
    first = _run(prepared, [reference, check], 1, settings)
    ref = _Reference(prepared, settings, reference, check, first[0].frames, first[1].frames)
    say(f"reference's own error {ref.error_pct:.3g} % ({'converged' if ref.converged else 'NOT converged'})")
    while not ref.converged and ref.refinements < REFERENCE_REFINEMENTS and ref.can_refine:
        ref.refine(say)

    store = _FrameStore()
    try:
        rows = _sweep(prepared, settings, tested, ref, store, "grid", say)
        stopped = None
        if ref.converged:
            stopped = _extend(prepared, settings, rows, ref, store, say)
    finally:
        store.close()

    times = np.array([r["seconds"] for r in rows])
    errs = np.array([r["rms_worst_pct"] for r in rows])
    front = pareto_front(times, errs)
    on_front = set(front.tolist())
    for k, r in enumerate(rows):
        r["pareto"] = k in on_front
        r["resolvable"] = bool(ref.converged and r["rms_worst_pct"] >= 2 * ref.error_pct)
        r["within_tolerance"], r["within_cap"] = _usable(r, settings)

    recommendation = None
    if ref.converged:
        ok = [r for r in rows if r["within_tolerance"] and r["within_cap"]]
        if ok:
            best = min(ok, key=lambda r: (r["cost"], r["seconds"]))
            recommendation = {k: best[k] for k in ("label", "substeps", "iterations", "seconds",
                                                   "seconds_per_frame", "rms_worst_pct", "phase")}
    for r in rows:
        r["recommended"] = recommendation is not None and r["label"] == recommendation["label"]
    conclusion = _conclusion(rows, recommendation, ref, settings, stopped)
    costs = measure_stage_costs(prepared.scene, _cost_setting(rows, recommendation, conclusion, ref))
    say(cost_line(costs))
    say(conclusion["text"])  # (the report's last line)
    grid_one_iter = [r for r in rows if r["iterations"] == 1 and r["phase"] == "grid"]
    order = observed_order(np.array([r["substeps"] for r in grid_one_iter]),
                           np.array([r["rms_worst_pct"] for r in grid_one_iter]))
    summary = {
        "opd_version": __version__,
        "scene": prepared.name,
        "frames": prepared.frames,
        "fps": prepared.fps,
        "particles": prepared.particle_count,
        "vertices": prepared.vertex_count,
        "tolerance_pct": settings.tolerance_pct,
        "max_seconds_per_frame": settings.max_seconds_per_frame,
        "observed_order_in_substeps": order,
        "equal_cost_groups": {str(c): [s.label for s in g] for c, g in equal_cost_groups(tested).items()},
        "extension": {"runs": sum(r["phase"] == "extension" for r in rows), "stopped": stopped},
        "settings": asdict(settings),
        "created_unix": time.time(),
    }
    result = ReportResult(rows=rows, reference=ref.info(), recommendation=recommendation,
                          converged=ref.converged, summary=summary, conclusion=conclusion,
                          stage_costs=costs)
    result.paths = write_report(out, result, front)
    return result


def _sweep(prepared: PreparedScene, settings: ReportSettings, todo: list[SolverSetting],
           ref: _Reference, store: _FrameStore, phase: str, say: Callable[[str], None]) -> list[dict[str, Any]]:
    """Run ``todo`` and measure each run against the reference; its frames go to ``store``."""
    rows: list[dict[str, Any] | None] = [None] * len(todo)

    def done(k: int, res: RunResult) -> None:
        errors = frame_errors(prepared, res.frames, ref.frames)
        store.put(todo[k].label, res.frames)
        res.frames = None  # (the store has them; the worker's copy is not kept)
        rows[k] = _row(prepared, todo[k], res, errors, phase)
        say(f"  {todo[k].label}: {res.seconds:.3g} s ({res.seconds / prepared.frames:.3g} s per frame), "
            f"worst RMS {errors['rms_worst_pct']:.3g} %")

    _run(prepared, todo, settings.repeats, settings, on_done=done)
    return [r for r in rows if r is not None]


def _extend(prepared: PreparedScene, settings: ReportSettings, rows: list[dict[str, Any]],
            ref: _Reference, store: _FrameStore, say: Callable[[str], None]) -> str | None:
    """Extend ``rows`` in place (see :mod:`.extend`) until one is within the tolerance and the
    cap; returns why the sweep stopped short of that, or None."""
    frontier = start_frontier(rows)
    while not any(all(_usable(r, settings)) for r in rows):
        measured = {SolverSetting(r["substeps"], r["iterations"]) for r in rows}
        model = TimeModel.fit([SolverSetting(r["substeps"], r["iterations"]) for r in rows],
                              [r["seconds_per_frame"] for r in rows])
        step = next_round(frontier, measured, model, settings.max_seconds_per_frame)
        if not step.settings:
            say(f"extension stopped: {step.stopped}")
            return step.stopped
        finest = max(st.substeps for st in step.settings)
        while ref.setting.substeps < 2 * finest:
            # the reference must stay twice as fine as anything it judges
            ref.refine(say)
            if not ref.converged:
                return f"the reference refined for {finest} substeps did not converge"
            for r in rows:
                r.update(frame_errors(prepared, store.get(r["label"]), ref.frames))
            say(f"  {len(rows)} runs measured again against {ref.setting.label}")
        best = min((r["rms_worst_pct"] for r in rows if r["finite"]), default=float("inf"))
        say(f"extending: no run within {settings.tolerance_pct:g} % yet (best {best:.3g} %); "
            + ", ".join(f"{st.label} (about {model.predict(st):.3g} s per frame)" for st in step.settings))
        new = _sweep(prepared, settings, list(step.settings), ref, store, "extension", say)
        rows.extend(new)
        frontier = pick_frontier(new)
    return None


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def _conclusion(rows: list[dict[str, Any]], recommendation: dict[str, Any] | None, ref: _Reference,
                settings: ReportSettings, stopped: str | None) -> dict[str, Any]:
    """The report's last line: a recommendation, or what came closest within the cap."""
    cap, tol = settings.max_seconds_per_frame, settings.tolerance_pct
    finite = [r for r in rows if r["finite"] and np.isfinite(r["rms_worst_pct"])]
    within_cap = [r for r in finite if r["within_cap"]]
    closest = min(within_cap, key=lambda r: (r["rms_worst_pct"], r["seconds"]), default=None)
    over = [r for r in finite if r["within_tolerance"] and not r["within_cap"]]
    over_cap = min(over, key=lambda r: (r["cost"], r["seconds"]), default=None)

    def brief(r: dict[str, Any] | None) -> dict[str, Any] | None:
        return None if r is None else {k: r[k] for k in ("label", "substeps", "iterations", "seconds",
                                                         "seconds_per_frame", "rms_worst_pct", "phase")}

    if not ref.converged:
        text = (f"no recommendation: the reference has not converged (its own error "
                f"{ref.error_pct:.3g} % is above {REFERENCE_OWN_ERROR_FRACTION:g} × the tolerance, "
                f"{REFERENCE_OWN_ERROR_FRACTION * tol:.3g} %), so the errors are not meaningful; raise "
                f"the tolerance to at least {ref.error_pct / REFERENCE_OWN_ERROR_FRACTION:.2g} %")
        kind = "not_converged"
    elif recommendation is not None:
        rec = recommendation
        text = (f"recommended: {_plural(rec['substeps'], 'substep')} × "
                f"{_plural(rec['iterations'], 'iteration')}, "
                f"{rec['rms_worst_pct']:.3g} % in {rec['seconds_per_frame']:.3g} s per frame "
                f"(tolerance {tol:g} %, cap {cap:g} s per frame)")
        kind = "recommended"
    else:
        if closest is not None:
            near = (f"closest was {closest['label']}, {closest['rms_worst_pct']:.3g} % in "
                    f"{closest['seconds_per_frame']:.3g} s per frame")
        else:
            near = "no run within the cap finished"
        text = (f"no setting within the cap of {cap:g} s per frame reaches the tolerance of {tol:g} %; "
                f"{near}")
        if over_cap is not None:
            text += (f"; {over_cap['label']} reaches it in {over_cap['seconds_per_frame']:.3g} s per "
                     f"frame, above the cap: raise the cap (--max-seconds-per-frame) to use it")
        elif stopped:
            text += f" (the sweep stopped: {stopped})"
        kind = "none_within_cap"
    return {"kind": kind, "text": text, "closest": brief(closest), "over_cap": brief(over_cap)}


def run_setting_errors(prepared: PreparedScene, frames: list[list[np.ndarray]],
                       reference: list[list[np.ndarray]]) -> dict[str, float]:
    """Errors of one run's frames against the reference's (both per frame, per body)."""
    return frame_errors(prepared, frames, reference)


def _atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)


CSV_COLUMNS = ("label", "phase", "substeps", "iterations", "seconds", "seconds_per_frame", "cost",
               "rms_last_pct", "max_last_pct", "rms_worst_pct", "max_worst_pct", "shape_residual",
               "max_penetration_rel", "energy_drift_rel", "finite", "pareto", "resolvable",
               "within_tolerance", "within_cap", "recommended")


def write_report(out: Path, result: ReportResult, front: np.ndarray) -> dict[str, Path]:
    """Write report.json, report.csv and report.png into ``out`` (each atomically)."""
    out.mkdir(parents=True, exist_ok=True)
    doc = {
        "summary": result.summary,
        "reference": result.reference,
        "converged": result.converged,
        "recommendation": result.recommendation,
        "conclusion": result.conclusion,
        "stage_costs": result.stage_costs,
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
    title = f"{result.summary['scene']}: error against time per frame"
    if not result.converged:
        title += " (reference NOT converged)"
    rec = next((k for k, r in enumerate(result.rows) if r["recommended"]), None)
    tmp_png = out / "report.png.tmp.png"
    write_plot(tmp_png, [r["seconds_per_frame"] for r in result.rows],
               [r["rms_worst_pct"] for r in result.rows], [r["label"] for r in result.rows],
               front.tolist(), title, result.summary["tolerance_pct"],
               result.reference["own_error_rms_worst_pct"],
               extension=[r["phase"] == "extension" for r in result.rows], recommended=rec,
               max_seconds_per_frame=result.summary["max_seconds_per_frame"],
               conclusion=result.conclusion.get("text"))
    os.replace(tmp_png, paths["png"])
    return paths


def _json_default(obj: Any) -> Any:
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def format_table(result: ReportResult) -> str:
    """The report as a fixed-width text table (terminal and Blender panel), ending in its
    conclusion: the recommendation with its time per frame, or what came closest."""
    lines = [f"{'setting':>10} {'sweep':>9} {'time s':>9} {'s/frame':>9} {'RMS last %':>11} "
             f"{'RMS worst %':>12} {'max worst %':>12} {'pareto':>6}"]
    for r in result.rows:
        mark = " <- recommended" if r["recommended"] else ""
        lines.append(f"{r['label']:>10} {r['phase']:>9} {r['seconds']:9.3g} {r['seconds_per_frame']:9.3g} "
                     f"{r['rms_last_pct']:11.3g} {r['rms_worst_pct']:12.3g} {r['max_worst_pct']:12.3g} "
                     f"{'*' if r['pareto'] else '':>6}{mark}")
    ref = result.reference
    lines.append(f"reference {ref['label']} (checked against {ref['check_label']}): own error "
                 f"{ref['own_error_rms_worst_pct']:.3g} %"
                 + ("" if result.converged else " -- NOT converged: errors above are not meaningful"))
    lines.append(result.conclusion["text"])
    return "\n".join(lines)
