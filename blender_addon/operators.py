"""Operators: ``opd.generate``, ``opd.bake``, ``opd.free_bake``, ``opd.report`` (the quality
report: error against run time), ``opd.apply_recommendation`` and ``opd.info``.

Each acts on the selected OPD objects, on all of them with ``all=True``, or on the objects named
in ``objects`` (comma separated; used by scripts). Heavy modules (numpy, numba, the core) are
imported inside ``execute``/``invoke`` so that registering the add-on stays fast. Every entry
point is wrapped in :func:`.reporting.reports_errors`: the core's ``OPDError`` and a missing
dependency become an ERROR report, anything else is a bug and shows its traceback.

``opd.bake`` is modal in the UI (a :class:`.bake_job.BakeJob` in a worker thread + a timer:
progress bar, status text, Esc cancels); in ``blender -b`` and the ``bpy`` module
``INVOKE_DEFAULT`` runs ``execute``, so it bakes synchronously and prints progress lines. Nothing
in Blender changes until the whole bake has succeeded: cancel or failure leaves every object
exactly as it was.
"""

from __future__ import annotations

import os
import tempfile
import time
from typing import Any, Literal

import bpy
from bpy.props import BoolProperty, StringProperty

from . import env
from .bake_job import BakeJob
from .reporting import naming, reports_errors

#: What operator callbacks return (the stubs' literal set).
Result = set[Literal["RUNNING_MODAL", "CANCELLED", "FINISHED", "PASS_THROUGH", "INTERFACE"]]

_SCOPE_ALL = BoolProperty(  # type: ignore[valid-type]
    name="All", description="Act on every OPD object in the scene, not only the selected ones", default=False,
    options={"SKIP_SAVE"},
)
_SCOPE_NAMES = StringProperty(  # type: ignore[valid-type]
    name="Objects", description="Comma-separated object names to act on (overrides the selection)", default="",
    options={"HIDDEN", "SKIP_SAVE"},
)


# ------------------------------------------------------------------ helpers
def _targets(op: Any, context: Any, roles: tuple[str, ...] = ("SOFT_BODY",)) -> list[Any]:
    """The objects ``op`` acts on; raises the core's ``InputError`` with the fix when there are none."""
    errors = env.light_core_module("errors")
    if op.objects:
        objs: list[Any] = []
        for name in [n.strip() for n in op.objects.split(",") if n.strip()]:
            obj: Any = bpy.data.objects.get(name)
            if obj is None:
                raise errors.InputError(f"{name}: no object of that name in this file; check the spelling")
            objs.append(obj)
        wrong = [o.name for o in objs if o.opd.role not in roles]
        if wrong:
            raise errors.InputError(
                f"{', '.join(wrong)}: OPD role is not Soft Body; set Properties ▸ Physics ▸ OPD ▸ Role to Soft Body"
            )
        return objs
    pool = context.scene.objects if op.all else context.selected_objects
    objs = [o for o in pool if o.opd.role in roles]
    if not objs:
        where = "in this scene" if op.all else "selected"
        raise errors.InputError(
            f"no OPD soft body {where}; select a mesh and set Properties ▸ Physics ▸ OPD ▸ Role to Soft Body"
        )
    return objs


def _fmt_time(seconds: float) -> str:
    if seconds != seconds or seconds < 0:  # NaN or unknown
        return "?"
    if seconds < 60:
        return f"{seconds:.0f} s"
    return f"{int(seconds // 60)} min {int(seconds % 60):02d} s"


# ------------------------------------------------------------------ operators
class OPD_OT_generate(bpy.types.Operator):
    """Generate the particle graph of the soft bodies and show it as a wireframe preview"""

    bl_idname = "opd.generate"
    bl_label = "Generate Particles"
    bl_options = {"REGISTER", "UNDO"}

    all: _SCOPE_ALL  # type: ignore[valid-type]
    objects: _SCOPE_NAMES  # type: ignore[valid-type]

    @reports_errors
    def execute(self, context: Any) -> Result:
        objs = _targets(self, context)
        env.core()
        from . import convert, output, scene_build

        generator = env.core_module("generator")
        preview = env.core_module("preview")
        transform_points = env.core_module("scene").transform_points
        results = []
        try:
            for obj in objs:  # generate all first: nothing is written if one fails
                with naming([obj.name]):
                    vertices, faces = scene_build.mesh_arrays(obj)
                    world = transform_points(convert.matrix_to_array(obj.matrix_world), vertices)
                    graph = generator.generate_graph(world, faces, scene_build.generator_settings(obj))
                results.append((obj, graph, preview.ellipsoid_mesh(graph, segments=8)))
        finally:
            env.forget_multiprocessing_main()
        for obj, graph, (pv, pf) in results:
            output.write_preview(context, obj, pv, pf)
            n = int(graph.x.shape[0])
            pairs = int(graph.nbr_idx.shape[0]) // 2
            bodies = int(graph.body.max()) + 1 if n else 0
            obj.opd.particle_count = n
            self.report({"INFO"}, f"{obj.name}: {n} particles, {pairs} neighbour pairs, {bodies} bodies")
            for warning in graph.meta.get("warnings", []):
                self.report({"WARNING"}, f"{obj.name}: {warning}")
        return {"FINISHED"}


class OPD_OT_bake(bpy.types.Operator):
    """Simulate the soft bodies over the scene's frame range and write shape keys or a point cache (Esc cancels)"""

    bl_idname = "opd.bake"
    bl_label = "Bake"
    bl_options = {"REGISTER", "UNDO"}

    all: _SCOPE_ALL  # type: ignore[valid-type]
    objects: _SCOPE_NAMES  # type: ignore[valid-type]

    _job: BakeJob | None = None
    _timer: Any = None

    def _prepare(self, context: Any) -> BakeJob:
        objs = _targets(self, context)
        with naming([o.name for o in objs]):
            return BakeJob(context, objs)

    def _finish(self, job: BakeJob) -> Result:
        try:
            if job.cancelled():
                self.report({"WARNING"}, f"{', '.join(job.body_names)}: bake cancelled; nothing was changed")
                return {"CANCELLED"}
            with naming(job.body_names):
                lines = job.apply()
            for line in lines:
                self.report({"WARNING"} if line.startswith("warning") else {"INFO"}, line)
            return {"FINISHED"}
        finally:
            job.cleanup()

    @reports_errors
    def execute(self, context: Any) -> Result:
        job = self._prepare(context)
        if env.first_compile_pending():
            print("OPD: compiling the solver kernels (first bake in this Blender session; "
                  "about 30 s with a cold cache, 1-2 s with a warm one)...", flush=True)
        last = [0.0]

        def printer(frame: int, total: int, elapsed: float, remaining: float) -> None:
            now = time.perf_counter()
            if frame >= total or now - last[0] >= 0.5:
                last[0] = now
                rate = frame / elapsed if elapsed > 0 else 0.0
                print(f"OPD bake: frame {frame}/{total}  {rate:.1f} frames/s  {_fmt_time(remaining)} left",
                      flush=True)

        job.run(progress=printer, log=lambda message: print(f"OPD: {message}", flush=True))
        if job.first_progress is not None:
            print(f"OPD: first frame done after {job.first_progress:.1f} s (generation + compile)", flush=True)
        status = self._finish(job)
        if status == {"FINISHED"}:
            for obj_name in job.body_names:
                print(f"OPD: {bpy.data.objects[obj_name].opd.last_report}", flush=True)
        return status

    @reports_errors
    def invoke(self, context: Any, event: Any) -> Result:
        if bpy.app.background or context.window is None:
            return self.execute(context)
        if context.scene.opd.is_baking:
            raise env.light_core_module("errors").InputError(
                "an OPD bake is already running; wait for it or press Esc to cancel it")
        job = self._prepare(context)
        self._job = job
        job.start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.25, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, max(job.total, 1))
        context.scene.opd.is_baking = True
        self._set_status(context, job)
        return {"RUNNING_MODAL"}

    def _set_status(self, context: Any, job: BakeJob) -> None:
        scene = context.scene
        if job.cancel_requested:
            text = "OPD: cancelling..."
        elif job.first_progress is None:
            text = f"OPD: {job.phase}..."
            if job.phase.startswith("compiling") and env.first_compile_pending():
                text = "OPD: compiling the solver (first bake after Blender starts, up to 30 s)..."
        else:
            rate = job.frame / job.elapsed if job.elapsed > 0 else 0.0
            text = (f"OPD: frame {job.frame}/{job.total}, {rate:.1f} frames/s, "
                    f"{_fmt_time(job.remaining)} left (Esc cancels)")
        scene.opd.status = text
        scene.opd.progress = job.frame / max(job.total, 1)
        context.window_manager.progress_update(job.frame)
        if context.workspace is not None:
            context.workspace.status_text_set(text)
        for area in context.screen.areas if context.screen else []:
            area.tag_redraw()

    def _end_modal(self, context: Any) -> None:
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)
        context.scene.opd.is_baking = False
        context.scene.opd.status = ""

    @reports_errors
    def modal(self, context: Any, event: Any) -> Result:
        job = self._job
        if job is None:
            return {"CANCELLED"}
        if event.type == "ESC" and event.value == "PRESS":
            job.cancel_requested = True
        if event.type == "TIMER":
            if job.done():
                self._end_modal(context)
                return self._finish(job)
            self._set_status(context, job)
        return {"PASS_THROUGH"}

    def cancel(self, context: Any) -> None:  # Blender closes the window mid-bake
        if self._job is not None:
            self._job.cancel_requested = True
        self._end_modal(context)


class OPD_OT_free_bake(bpy.types.Operator):
    """Remove the shape keys, Mesh Cache modifier, cache file and preview that OPD made (nothing else)"""

    bl_idname = "opd.free_bake"
    bl_label = "Free Bake"
    bl_options = {"REGISTER", "UNDO"}

    all: _SCOPE_ALL  # type: ignore[valid-type]
    objects: _SCOPE_NAMES  # type: ignore[valid-type]

    @reports_errors
    def execute(self, context: Any) -> Result:
        objs = _targets(self, context)
        env.ensure_dependencies()  # output needs numpy
        from . import output

        for obj in objs:
            output.remove_outputs(obj)
            output.remove_preview(obj)
            obj.opd.last_report = ""
            obj.opd.particle_count = 0
            self.report({"INFO"}, f"{obj.name}: OPD bake freed")
        return {"FINISHED"}


class OPD_OT_info(bpy.types.Operator):
    """Report what OPD knows about the soft bodies: particles, baked frames, output, last bake"""

    bl_idname = "opd.info"
    bl_label = "Info"
    bl_options = {"REGISTER"}

    all: _SCOPE_ALL  # type: ignore[valid-type]
    objects: _SCOPE_NAMES  # type: ignore[valid-type]

    @reports_errors
    def execute(self, context: Any) -> Result:
        objs = _targets(self, context)
        for obj in objs:
            o = obj.opd
            where = f"point cache {o.cache_file}" if o.cache_file else (
                f"{o.baked_frames} shape keys" if o.baked_frames else "not baked")
            text = (f"{obj.name}: {len(obj.data.vertices)} vertices, "
                    f"{o.particle_count or 'no'} generated particles, {where}")
            if o.last_report:
                text += f"; last bake: {o.last_report}"
            print(f"OPD: {text}", flush=True)
            self.report({"INFO"}, text)
        return {"FINISHED"}


#: Name of the image datablock the quality report's plot is loaded into (OPD-owned).
REPORT_IMAGE = "OPD Quality Report"


class OPD_OT_report(bpy.types.Operator):
    """Quality report: sweep substeps × iterations on these bodies and show the error against run time"""

    bl_idname = "opd.report"
    bl_label = "Quality Report"
    bl_options = {"REGISTER"}

    all: _SCOPE_ALL  # type: ignore[valid-type]
    objects: _SCOPE_NAMES  # type: ignore[valid-type]

    @reports_errors
    def execute(self, context: Any) -> Result:
        import json

        objs = _targets(self, context)
        s = context.scene.opd
        env.core()
        from . import scene_build

        report = env.core_module("report")
        try:
            with naming([o.name for o in objs]):
                scene = scene_build.build_scene(context.scene, objs, scene_build.collider_objects(context.scene))
                settings = report.ReportSettings(
                    frames=s.report_frames or None, tolerance_pct=100.0 * s.report_tolerance,
                    max_substeps=s.report_max_substeps, max_iterations=s.report_max_iterations,
                    repeats=2, workers=1,  # in-process: Blender's executable cannot host spawned workers
                )
                if bpy.data.filepath:
                    out_dir = os.path.join(os.path.dirname(bpy.path.abspath("//")), "opd_report")
                else:
                    out_dir = tempfile.mkdtemp(prefix="opd_report_")
                result = report.run_report(scene, out_dir, settings,
                                           progress=lambda msg: print(f"OPD report: {msg}", flush=True))
        finally:
            env.forget_multiprocessing_main()
        table = report.format_table(result)
        print(table, flush=True)
        s.report_json = json.dumps({
            "rows": [{k: r[k] for k in ("label", "substeps", "iterations", "seconds", "rms_worst_pct", "pareto")}
                     for r in result.rows],
            "recommendation": result.recommendation,
            "converged": result.converged,
            "reference_error_pct": result.reference["own_error_rms_worst_pct"],
            "folder": str(result.paths["json"].parent),
        })
        _load_report_image(str(result.paths["png"]))
        if not result.converged:
            self.report({"WARNING"}, "quality report: the reference has not converged, so the errors are not "
                                     "meaningful; lower Max Substeps or raise the tolerance")
        elif result.recommendation:
            rec = result.recommendation
            self.report({"INFO"}, f"quality report: {rec['substeps']} substeps × {rec['iterations']} iterations "
                                  f"is the cheapest within tolerance ({rec['rms_worst_pct']:.3g} %)")
        else:
            self.report({"WARNING"}, "quality report: no tested setting is within the tolerance; raise the "
                                     "tolerance or Max Substeps")
        return {"FINISHED"}


def _load_report_image(path: str) -> None:
    """Load the plot into OPD's own image datablock, replacing the previous report's."""
    old: Any = bpy.data.images.get(REPORT_IMAGE)
    if old is not None and old.get("opd_created"):
        bpy.data.images.remove(old)
    img: Any = bpy.data.images.load(path, check_existing=False)
    img.name = REPORT_IMAGE
    img["opd_created"] = True
    img.pack()  # the .blend keeps the plot even when the report folder is gone


class OPD_OT_apply_recommendation(bpy.types.Operator):
    """Use the quality report's recommended substeps and iterations for this scene"""

    bl_idname = "opd.apply_recommendation"
    bl_label = "Apply Recommendation"
    bl_options = {"REGISTER", "UNDO"}

    @reports_errors
    def execute(self, context: Any) -> Result:
        import json

        s = context.scene.opd
        rec = json.loads(s.report_json).get("recommendation") if s.report_json else None
        if not rec:
            raise env.light_core_module("errors").InputError(
                "no recommendation: run the quality report first (and get a converged reference)")
        s.substeps, s.iterations = int(rec["substeps"]), int(rec["iterations"])
        self.report({"INFO"}, f"substeps = {s.substeps}, iterations = {s.iterations}")
        return {"FINISHED"}


classes = (OPD_OT_generate, OPD_OT_bake, OPD_OT_free_bake, OPD_OT_info, OPD_OT_report,
           OPD_OT_apply_recommendation)
