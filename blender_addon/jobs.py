"""Running a job (generate, bake) as a modal operator: a worker thread, a timer, a progress bar in
the panel and the status bar, Esc (or the Cancel button) to stop.

:class:`ModalJob` is the operator half shared by ``opd.generate`` and ``opd.bake``. ``invoke``
only starts the modal handler and shows "Preparing..."; the main-thread preparation (reading the
meshes; on the first use in a session also importing numba and the core) runs on the first timer
tick, after Blender has drawn that status, so no click freezes the window without saying why. In
``blender -b`` and the ``bpy`` module ``INVOKE_DEFAULT`` runs ``execute``, which does the same
work synchronously and prints progress lines.

One OPD job runs at a time in a Blender session (:data:`running`); its state for drawing is in
``scene.opd`` (``job``, ``status``, ``progress``), which every panel reads without touching the
job. Nothing here calls an operator: Blender 3.4 crashes when a script calls one from a timer
while a Python thread runs.
"""

from __future__ import annotations

import time
from typing import Any, Literal

import bpy

from . import env
from .reporting import naming

Result = set[Literal["RUNNING_MODAL", "CANCELLED", "FINISHED", "PASS_THROUGH", "INTERFACE"]]

#: Seconds between the timer ticks that poll the worker and redraw the progress.
TICK_S = 0.2
#: Least seconds between redraws of the 3D views' sidebars, which are redrawn only when the
#: phase or the frame changed (not for seconds counting up). With region overlap (the default)
#: a sidebar is drawn over its viewport, so redrawing it redraws the viewport: on a machine that
#: draws in software, redrawing the viewport every tick made the solver's first compile 2.7×
#: slower (53 s → 142 s under Xvfb); redrawing the Properties editor every tick cost nothing.
SIDEBAR_EVERY_S = 2.0
#: The job running in this Blender session, if any (``opd.cancel`` reaches it through this).
running: dict[str, Any] = {"job": None}


def request_cancel() -> bool:
    """Ask the running job to stop; False when none runs."""
    job = running["job"]
    if job is None:
        return False
    job.cancel_requested = True
    return True


def _redraw(context: Any, sidebars: bool) -> None:
    """Redraw what shows the progress: the Properties editors, the 3D views' sidebars if
    ``sidebars``, and the status bar (``status_text_set`` redraws it)."""
    wm = context.window_manager
    for window in wm.windows:
        for area in window.screen.areas:
            if area.type == "PROPERTIES":
                area.tag_redraw()
            elif area.type == "VIEW_3D" and sidebars:
                for region in area.regions:
                    if region.type == "UI":
                        region.tag_redraw()


_last_sidebar_redraw: list[Any] = [0.0, ""]


def set_status(context: Any, kind: str, text: str, fraction: float) -> None:
    """Show the running job's status; redraws only when it changed (the seconds tick once a
    second), and the sidebars at most every :data:`SIDEBAR_EVERY_S`."""
    s = context.scene.opd
    percent = 100.0 * min(max(fraction, 0.0), 1.0)
    if s.job == kind and s.status == text and abs(s.progress - percent) < 0.5:
        return
    s.job = kind
    s.status = text
    s.progress = percent
    if context.workspace is not None:
        context.workspace.status_text_set(f"OPD: {text}  (Esc cancels)")
    # the sidebars only when the phase or frame changed, not for the seconds counting up
    now = time.perf_counter()
    head = text.partition(" · ")[0]
    sidebars = head != _last_sidebar_redraw[1] and now - _last_sidebar_redraw[0] >= SIDEBAR_EVERY_S
    if sidebars:
        _last_sidebar_redraw[:] = [now, head]
    _redraw(context, sidebars)


def clear_status(context: Any) -> None:
    s = context.scene.opd
    s.job = "NONE"
    s.status = ""
    s.progress = 0.0
    for workspace in bpy.data.workspaces:
        workspace.status_text_set(None)
    _redraw(context, sidebars=True)


class ModalJob:
    """Mixin for an operator whose work is a job with ``start``/``done``/``status``/``apply``.

    Subclasses define ``kind`` (``"GENERATE"`` or ``"BAKE"``), ``_prepare(context) -> job`` and
    may override ``_finished(job, lines)``.
    """

    kind = "NONE"
    _job: Any = None
    _timer: Any = None

    def _prepare(self, context: Any) -> Any:
        raise NotImplementedError

    def _report_lines(self, lines: list[str]) -> None:
        report: Any = getattr(self, "report")
        for line in lines:
            report({"WARNING"} if line.startswith("warning") else {"INFO"}, line)

    def _finish(self, job: Any) -> Result:
        """Apply a finished job (or report its cancel); always cleans its temporary files."""
        report: Any = getattr(self, "report")
        try:
            if job.cancelled():
                report({"WARNING"}, f"{', '.join(job.body_names)}: cancelled; nothing was changed")
                return {"CANCELLED"}
            with naming(job.body_names):
                lines = job.apply()
            self._report_lines(lines)
            return {"FINISHED"}
        finally:
            job.cleanup()

    def _start_modal(self, context: Any) -> Result:
        if running["job"] is not None or context.scene.opd.job != "NONE":
            if running["job"] is not None:
                raise env.light_core_module("errors").InputError(
                    "an OPD job is already running; wait for it or press Esc to cancel it")
            context.scene.opd.job = "NONE"  # left over from a session that crashed
        wm = context.window_manager
        self._job = None
        self._timer = wm.event_timer_add(TICK_S, window=context.window)
        wm.modal_handler_add(self)
        running["job"] = self  # claimed until the job exists (then the job itself)
        set_status(context, self.kind, "Preparing...", 0.0)
        return {"RUNNING_MODAL"}

    def _end_modal(self, context: Any) -> None:
        if self._timer is not None:
            context.window_manager.event_timer_remove(self._timer)
            self._timer = None
        running["job"] = None
        clear_status(context)

    def _tick(self, context: Any) -> Result | None:
        """One timer tick: prepare and start, poll, or finish. Returns the modal's result when done."""
        if self._job is None:
            if getattr(self, "cancel_requested", False):
                self._end_modal(context)
                return {"CANCELLED"}
            self._job = self._prepare(context)  # raises on bad input: reported, modal ended
            running["job"] = self._job
            self._job.start()
        job = self._job
        if job.done():
            self._end_modal(context)
            return self._finish(job)
        text, fraction = job.status()
        set_status(context, self.kind, text, fraction)
        return None

    def modal(self, context: Any, event: Any) -> Result:
        if event.type == "ESC" and event.value == "PRESS":
            if self._job is not None:
                self._job.cancel_requested = True
            else:
                setattr(self, "cancel_requested", True)
            return {"RUNNING_MODAL"}  # Esc is the job's: it must not also leave an edit mode
        if event.type == "TIMER" and self._timer is not None:
            try:
                result = self._tick(context)
            except BaseException:
                if self._job is not None:
                    self._job.cancel_requested = True
                    self._job.cleanup()
                self._end_modal(context)
                raise  # reports_errors turns an OPDError into a report
            if result is not None:
                return result
        return {"PASS_THROUGH"}

    def cancel(self, context: Any) -> None:  # Blender ends the modal (closing the window, loading a file)
        if self._job is not None:
            self._job.cancel_requested = True
        self._end_modal(context)


def draw_status_bar(self: Any, context: Any) -> None:
    """Appended to the status bar: the running job's progress bar and a cancel button (the
    details are in the status text on the left)."""
    s = getattr(context.scene, "opd", None)
    if s is None or s.job == "NONE":
        return
    from . import panels

    row = self.layout.row(align=True)
    row.ui_units_x = 11
    panels.draw_progress(row, s, details=False)
    row.operator("opd.cancel", text="", icon="X")
