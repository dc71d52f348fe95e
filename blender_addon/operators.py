"""Operators: ``opd.generate``, ``opd.bake``, ``opd.cancel``, ``opd.free_bake``,
``opd.clear_particles``, ``opd.report`` (the quality report: error against run time),
``opd.apply_recommendation`` and ``opd.info``.

Each acts on the selected OPD objects, on all of them with ``all=True``, or on the objects named
in ``objects`` (comma separated; used by scripts). Heavy modules (numpy, numba, the core) are
imported inside ``execute``/``invoke`` so that registering the add-on stays fast. Every entry
point is wrapped in :func:`.reporting.reports_errors`: the core's ``OPDError`` and a missing
dependency become an ERROR report, anything else is a bug and shows its traceback.

``opd.generate``, ``opd.bake`` and ``opd.report`` are modal in the UI (a
:class:`.generate_job.GenerateJob`, :class:`.bake_job.BakeJob` or :class:`.report_job.ReportJob`
in a worker thread + a timer, :class:`.jobs.ModalJob`: progress bar, status text, Esc cancels); in ``blender -b`` and the ``bpy`` module ``INVOKE_DEFAULT`` runs
``execute``, so they run synchronously and print progress lines. Nothing in Blender changes until
the whole job has succeeded: cancel or failure leaves every object exactly as it was.
"""

from __future__ import annotations

import time
from typing import Any

import bpy
from bpy.props import BoolProperty, StringProperty

from . import env, jobs, progress
from .bake_job import BakeJob
from .generate_job import GenerateJob
from .jobs import ModalJob, Result
from .report_job import ReportJob
from .reporting import naming, reports_errors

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


# ------------------------------------------------------------------ operators
class OPD_OT_generate(ModalJob, bpy.types.Operator):
    """Fill the soft bodies with particles and show them (Esc cancels); a bake reuses them while the mesh, transform and particle settings stay the same"""

    bl_idname = "opd.generate"
    bl_label = "Generate Particles"
    bl_options = {"REGISTER", "UNDO"}

    all: _SCOPE_ALL  # type: ignore[valid-type]
    objects: _SCOPE_NAMES  # type: ignore[valid-type]

    kind = "GENERATE"

    def _prepare(self, context: Any) -> GenerateJob:
        objs = _targets(self, context)
        with naming([o.name for o in objs]):
            return GenerateJob(context, objs)

    @reports_errors
    def execute(self, context: Any) -> Result:
        job = self._prepare(context)
        for name in job.to_generate:
            print(f"OPD: generating the particles of {name}...", flush=True)
        job.run()
        return self._finish(job)

    @reports_errors
    def invoke(self, context: Any, event: Any) -> Result:
        if bpy.app.background or context.window is None:
            return self.execute(context)
        _targets(self, context)  # a wrong selection is said at once, not after "Preparing..."
        return self._start_modal(context)

    @reports_errors
    def modal(self, context: Any, event: Any) -> Result:
        return ModalJob.modal(self, context, event)


class OPD_OT_bake(ModalJob, bpy.types.Operator):
    """Simulate the selected soft bodies over the scene's frame range and write shape keys or a point cache (Esc cancels)"""

    bl_idname = "opd.bake"
    bl_label = "Bake"
    bl_options = {"REGISTER", "UNDO"}

    all: _SCOPE_ALL  # type: ignore[valid-type]
    objects: _SCOPE_NAMES  # type: ignore[valid-type]

    kind = "BAKE"

    def _prepare(self, context: Any) -> BakeJob:
        objs = _targets(self, context)
        with naming([o.name for o in objs]):
            return BakeJob(context, objs)

    @reports_errors
    def execute(self, context: Any) -> Result:
        job = self._prepare(context)
        if job.first_compile:
            estimate = progress.format_seconds(job.compile_estimate or 0.0)
            print(f"OPD: the first bake in this Blender session loads or compiles the solver kernels "
                  f"(about {estimate} here{' from the cache' if job.compile_cached else ''})...", flush=True)
        last = [0.0]

        def printer(frame: int, total: int, elapsed: float, remaining: float) -> None:
            now = time.perf_counter()
            if frame >= total or now - last[0] >= 0.5:
                last[0] = now
                print(f"OPD bake: {job.clock.text().replace('Frame', 'frame')}", flush=True)

        job.run(progress_fn=printer, log=lambda message: print(f"OPD: {message}", flush=True))
        if job.first_progress is not None:
            print(f"OPD: first frame after {job.first_progress:.1f} s (particles + weights + compile)", flush=True)
        status = self._finish(job)
        if status == {"FINISHED"}:
            for obj_name in job.body_names:
                print(f"OPD: {bpy.data.objects[obj_name].opd.last_report}", flush=True)
        return status

    @reports_errors
    def invoke(self, context: Any, event: Any) -> Result:
        if bpy.app.background or context.window is None:
            return self.execute(context)
        _targets(self, context)
        return self._start_modal(context)

    @reports_errors
    def modal(self, context: Any, event: Any) -> Result:
        return ModalJob.modal(self, context, event)


class OPD_OT_cancel(bpy.types.Operator):
    """Stop the running OPD job (like Esc): a bake then changes nothing"""

    bl_idname = "opd.cancel"
    bl_label = "Cancel"
    bl_options = {"REGISTER"}

    @reports_errors
    def execute(self, context: Any) -> Result:
        if not jobs.request_cancel():
            self.report({"INFO"}, "no OPD job is running")
        return {"FINISHED"}


class OPD_OT_free_bake(bpy.types.Operator):
    """Remove the baked shape keys, Mesh Cache modifier and cache files that OPD made (nothing else); the particles stay"""

    bl_idname = "opd.free_bake"
    bl_label = "Free Bake"
    bl_options = {"REGISTER", "UNDO"}

    all: _SCOPE_ALL  # type: ignore[valid-type]
    objects: _SCOPE_NAMES  # type: ignore[valid-type]

    @reports_errors
    def execute(self, context: Any) -> Result:
        objs = _targets(self, context)
        env.ensure_dependencies()  # output needs numpy
        from . import output, particle_preview

        for obj in objs:
            output.remove_outputs(obj)
            prev = particle_preview.preview_object(obj)
            if prev is not None:
                output.remove_outputs(prev)  # its motion; the particles stay for the next bake
            obj.opd.last_report = ""
            self.report({"INFO"}, f"{obj.name}: OPD bake freed")
        return {"FINISHED"}


class OPD_OT_clear_particles(bpy.types.Operator):
    """Forget the generated particles and delete their preview (the next bake generates them again)"""

    bl_idname = "opd.clear_particles"
    bl_label = "Clear Particles"
    bl_options = {"REGISTER", "UNDO"}

    all: _SCOPE_ALL  # type: ignore[valid-type]
    objects: _SCOPE_NAMES  # type: ignore[valid-type]

    @reports_errors
    def execute(self, context: Any) -> Result:
        objs = _targets(self, context)
        env.ensure_dependencies()
        from . import particle_preview, particles

        for obj in objs:
            particle_preview.remove_preview(obj)
            particles.clear(obj)
            self.report({"INFO"}, f"{obj.name}: particles cleared")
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


class OPD_OT_report(ModalJob, bpy.types.Operator):
    """Quality report: sweep substeps × iterations on the selected bodies and show the error against run time"""

    bl_idname = "opd.report"
    bl_label = "Quality Report"
    bl_options = {"REGISTER"}

    all: _SCOPE_ALL  # type: ignore[valid-type]
    objects: _SCOPE_NAMES  # type: ignore[valid-type]

    kind = "REPORT"

    def _prepare(self, context: Any) -> ReportJob:
        objs = _targets(self, context)
        with naming([o.name for o in objs]):
            return ReportJob(context, objs)

    @reports_errors
    def execute(self, context: Any) -> Result:
        job = self._prepare(context)
        job.run()
        return self._finish(job)

    @reports_errors
    def invoke(self, context: Any, event: Any) -> Result:
        if bpy.app.background or context.window is None:
            return self.execute(context)
        _targets(self, context)
        return self._start_modal(context)

    @reports_errors
    def modal(self, context: Any, event: Any) -> Result:
        return ModalJob.modal(self, context, event)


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


classes = (OPD_OT_generate, OPD_OT_bake, OPD_OT_cancel, OPD_OT_free_bake, OPD_OT_clear_particles, OPD_OT_info,
           OPD_OT_report, OPD_OT_apply_recommendation)
