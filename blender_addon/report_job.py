"""The quality report as a job (like :mod:`.bake_job`): the scene read in the main thread, the
sweep of substeps × iterations run in a worker thread (minutes for a large body), the table,
plot and conclusion shown in the main thread. When no swept setting is within the tolerance the
core's sweep goes on past Max Substeps until one is or the cost cap (Max Time, seconds per frame)
is reached; the conclusion recommends a setting or says which came closest.

The report simulates the particles the bodies keep (:mod:`.particles`) when nothing that shapes
them changed, so it measures the body that will be baked. The core's sweep cannot stop midway:
Esc discards its result when the run in progress ends.
"""

from __future__ import annotations

import json
import os
import tempfile
import threading
import time
from typing import Any

import bpy

from . import env, particles, progress

#: Name of the image datablock the quality report's plot is loaded into (OPD-owned).
REPORT_IMAGE = "OPD Quality Report"


class ReportJob:
    """A quality report of ``bodies``; same interface as :class:`.bake_job.BakeJob`."""

    def __init__(self, context: Any, bodies: list[Any]) -> None:
        env.core()
        from . import scene_build

        report = env.core_module("report")
        s = context.scene.opd
        self.body_names = [o.name for o in bodies]
        self.scene_name = context.scene.name
        colliders = scene_build.collider_objects(context.scene)
        readings = scene_build.read(context.scene, bodies, colliders)  # the animated scene, as a bake reads it
        inputs = {o.name: scene_build.particle_inputs(o, readings[o.name]) for o in bodies}
        specs = [scene_build.body_spec(o, inputs[o.name], particles.stored_graph(o, inputs[o.name].key),
                                       readings[o.name])
                 for o in bodies]
        self.scene = scene_build.build_scene(context.scene, bodies, colliders, body_specs=specs, readings=readings)
        self.settings = report.ReportSettings(
            frames=s.report_frames or None, tolerance_pct=100.0 * s.report_tolerance,
            max_substeps=s.report_max_substeps, max_iterations=s.report_max_iterations,
            max_seconds_per_frame=s.report_max_seconds_per_frame,
            repeats=2, workers=1,  # in-process: Blender's executable cannot host spawned workers
        )
        grid = env.core_module("report.grid")
        self.settings_count = len(grid.sweep_settings(self.settings.max_substeps, self.settings.max_iterations))
        if bpy.data.filepath:
            self.out_dir = os.path.join(os.path.dirname(bpy.path.abspath("//")), "opd_report")
        else:
            self.out_dir = tempfile.mkdtemp(prefix="opd_report_")
        self.cancel_requested = False
        self.result: Any = None
        self.error: BaseException | None = None
        self.done_settings = 0
        self.setting_word = "Setting"  # "Extending: setting" once the sweep goes past its limits
        self.phase = "Preparing..."
        self.phase_started = time.perf_counter()
        self._thread: threading.Thread | None = None

    # worker side: no bpy here ------------------------------------------------------------
    def _say(self, message: str) -> None:
        """Follow the core's progress lines (:func:`opd_core.report.run_report`): the reference,
        one line per tested setting, and the extension's rounds, which add settings."""
        print(f"OPD report: {message}", flush=True)
        if message.startswith("  ") and "measured again" not in message:  # one tested setting finished
            self.done_settings += 1
            self.phase = f"{self.setting_word} {min(self.done_settings + 1, self.settings_count)}/{self.settings_count}"
        elif message.startswith("extending:"):
            # "extending: no run within 1 % yet (best 3.2 %); 32s×1i (about 0.2 s per frame), ..."
            self.settings_count = self.done_settings + max(message.count(" s per frame)"), 1)
            self.setting_word = "Extending: setting"
            self.phase = f"{self.setting_word} {self.done_settings + 1}/{self.settings_count}"
        elif message.startswith(("reference ", "refining")):
            self.phase = "Reference run"
        elif message.startswith("reference's own error") and self.done_settings == 0:
            self.phase = f"Setting 1/{self.settings_count}"
        self.phase_started = time.perf_counter()

    def run(self) -> None:
        report = env.core_module("report")
        try:
            self.phase, self.phase_started = "Preparing the particles", time.perf_counter()
            self.result = report.run_report(self.scene, self.out_dir, self.settings, progress=self._say)
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread, re-raised by apply()
            self.error = exc
        env.forget_multiprocessing_main()

    def start(self) -> None:
        self._thread = threading.Thread(target=self.run, name="opd-report", daemon=True)
        self._thread.start()

    def done(self) -> bool:
        return self._thread is not None and not self._thread.is_alive()

    def status(self) -> tuple[str, float]:
        fraction = self.done_settings / max(self.settings_count, 1)
        if self.cancel_requested:
            return "Cancelling after the current run...", fraction
        return f"{self.phase} · {progress.format_seconds(time.perf_counter() - self.phase_started)}", fraction

    # main-thread side ---------------------------------------------------------------------
    def cancelled(self) -> bool:
        return self.cancel_requested and self.error is None

    def apply(self) -> list[str]:
        """Show the table, the plot and the conclusion; returns report lines (the conclusion)."""
        if self.error is not None:
            raise self.error
        report = env.core_module("report")
        result = self.result
        print(report.format_table(result), flush=True)
        if result.stage_costs:
            print(env.core_module("report.stage_costs").cost_line(result.stage_costs), flush=True)
        scene: Any = bpy.data.scenes.get(self.scene_name)
        if scene is None:
            raise env.core_module("errors").OPDError(
                f"{self.scene_name}: the scene was deleted or renamed during the quality report; run it again")
        scene.opd.report_json = json.dumps({
            "rows": [{k: r[k] for k in ("label", "substeps", "iterations", "seconds", "seconds_per_frame",
                                        "rms_worst_pct", "pareto", "recommended")}
                     for r in result.rows],
            "recommendation": result.recommendation,
            "conclusion": {"kind": result.conclusion.get("kind"), "text": conclusion_text(result.conclusion)},
            "converged": result.converged,
            "reference_error_pct": result.reference["own_error_rms_worst_pct"],
            "folder": str(result.paths["json"].parent),
            # what each solver stage costs per frame at the recommended setting
            "stage_costs": result.stage_costs,
        })
        _load_report_image(str(result.paths["png"]))
        text = conclusion_text(result.conclusion)
        if result.recommendation:
            return [f"quality report: {text}"]
        return [f"warning: quality report: {text}"]

    def cleanup(self) -> None:
        pass


def conclusion_text(conclusion: dict[str, Any]) -> str:
    """The report's conclusion (its last line) in the panel's words: the core names the
    command-line option for the cost cap, the add-on its setting."""
    return str(conclusion.get("text", "")).replace("(--max-seconds-per-frame)", "(Max Time)")


def _load_report_image(path: str) -> None:
    """Load the plot into OPD's own image datablock, replacing the previous report's."""
    old: Any = bpy.data.images.get(REPORT_IMAGE)
    if old is not None and old.get("opd_created"):
        bpy.data.images.remove(old)
    img: Any = bpy.data.images.load(path, check_existing=False)
    img.name = REPORT_IMAGE
    img["opd_created"] = True
    img.pack()  # the .blend keeps the plot even when the report folder is gone
