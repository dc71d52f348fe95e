"""Drive the installed legacy add-on in a real Blender 3.4 window, as an artist would; run by
tests/test_addon_window.py under Xvfb with ``--enable-event-simulate``.

    blender --enable-event-simulate SCENE.blend --python window_session.py -- RESULT.json ARTIFACTS_DIR

Every action is an event Blender's own event loop handles (``window.event_simulate``): hot keys
pressed with the mouse over the Properties editor invoke ``opd.generate`` / ``opd.bake`` /
``opd.free_bake`` exactly as their buttons do (invoke → modal operator → its timer), Esc cancels,
Ctrl+Z undoes. The script never calls an operator while a job's thread runs (Blender 3.4 crashes
when a script calls one from a timer while any Python thread runs); screenshots are taken of the
X display by another process (``$OPD_GRAB_PYTHON``, the test's Python with Pillow).

Checks are recorded (ok + detail) and the session goes on, so one run reports all of them; the
result JSON also holds the measured waits and the status texts the panel showed.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import subprocess
import sys
import tempfile
import time
import traceback
from typing import Any, Callable, Iterator

import bpy

result_path, artifacts = sys.argv[sys.argv.index("--") + 1:][:2]
os.makedirs(artifacts, exist_ok=True)
T0 = time.perf_counter()
results: dict[str, Any] = {"checks": {}, "timings": {}, "statuses": {}, "screenshots": [], "log": []}
jobs = importlib.import_module("opd.jobs")
particle_preview = importlib.import_module("opd.particle_preview")


def log(message: str) -> None:
    line = f"[{time.perf_counter() - T0:6.1f} s] {message}"
    results["log"].append(line)
    print("WINDOW " + line, flush=True)


def record(name: str, fn: Callable[[], Any]) -> None:
    try:
        detail = fn()
        results["checks"][name] = {"ok": True, "detail": "" if detail is None else str(detail)}
    except Exception:  # noqa: BLE001 - recorded, the session goes on
        results["checks"][name] = {"ok": False, "detail": traceback.format_exc()}
    log(f"check {name}: {'ok' if results['checks'][name]['ok'] else 'FAILED'}")


def finish() -> None:
    with open(result_path, "w", encoding="utf-8") as f:
        json.dump(results, f, indent=1)
    log("done")


# ------------------------------------------------------------------ the window
window = bpy.context.window_manager.windows[0]
screen = window.screen


def area(kind: str) -> Any:
    return max((a for a in screen.areas if a.type == kind), key=lambda a: a.width * a.height)


properties = area("PROPERTIES")
view3d = area("VIEW_3D")
properties.spaces.active.context = "PHYSICS"
obj = bpy.data.objects["Suzanne"]
bpy.context.view_layer.objects.active = obj
obj.select_set(True)
view3d.spaces.active.show_region_ui = True  # the sidebar, for its OPD tab
scene = bpy.context.scene
scene.frame_start, scene.frame_end = 1, 36

# hot keys for the buttons (what a click on them invokes, in the editor under the mouse)
keymap = bpy.context.window_manager.keyconfigs.addon.keymaps.new(name="Window", space_type="EMPTY")
for key, idname in (("F5", "opd.generate"), ("F6", "opd.bake"), ("F7", "opd.free_bake"), ("F8", "opd.report")):
    keymap.keymap_items.new(idname, key, "PRESS")


mouse = [0, 0]


def event(kind: str, value: str, **modifiers: bool) -> None:
    """One event at the mouse position (``event_simulate`` puts every event at x, y: 0, 0 if
    not given, which is another editor)."""
    window.event_simulate(kind, value, x=mouse[0], y=mouse[1], **modifiers)


def hover(a: Any, region: Any = None) -> None:
    box = region or a
    mouse[:] = [box.x + box.width // 2, box.y + box.height // 2]
    event("MOUSEMOVE", "NOTHING")


def press(key: str, over: Any = None, **modifiers: bool) -> None:
    """A key press with the mouse over ``over`` (the Properties editor): what clicking the
    button of the operator the key is bound to does, in that editor's context."""
    hover(over or properties)
    event(key, "PRESS", **modifiers)
    event(key, "RELEASE", **modifiers)


def frame_view() -> None:
    """Look at Suzanne and the ground she falls on (data, not an operator)."""
    r3d = view3d.spaces.active.region_3d
    r3d.view_location = (0.0, 0.0, 0.7)
    r3d.view_distance = 6.5


def scroll(a: Any, steps: int) -> None:
    """Scroll an editor by mouse-wheel steps (down for positive)."""
    for i in range(abs(steps)):
        # a real move before each (Blender drops a wheel event whose mouse has not moved)
        mouse[:] = [a.x + a.width // 2 + (i % 2), a.y + a.height // 2 + (i % 3)]
        event("MOUSEMOVE", "NOTHING")
        event("WHEELDOWNMOUSE" if steps > 0 else "WHEELUPMOUSE", "PRESS")


def shots(name: str, panel_scrolls: tuple[int, ...] = ()) -> Iterator[float]:
    """Let Blender redraw, then grab; then the Properties editor scrolled by each of
    ``panel_scrolls`` wheel steps (and back to the top)."""
    hover(properties)  # a mouse move makes Blender finish laying out panels that appeared
    yield 0.4
    grab(name)
    done = 0
    for i, steps in enumerate(panel_scrolls):
        hover(properties)
        yield 0.2  # (the first wheel events after a screenshot are lost without this pause)
        scroll(properties, steps - done)
        done = steps
        yield 0.8  # Blender scrolls smoothly
        grab(f"{name}_scrolled{i + 1}", parts=("panel",))
    if done:
        scroll(properties, -done - 5)
        yield 0.2


def grab(name: str, parts: tuple[str, ...] = ("window", "panel", "viewport", "statusbar")) -> None:
    """Screenshot of the whole window plus crops of the Properties editor, the 3D view and the
    status bar, taken from outside (no operator: a job's thread may be running)."""
    boxes = {"window": (0, 0, window.width, window.height)}
    for label, a in (("panel", properties), ("viewport", view3d)):
        boxes[label] = (a.x, window.height - a.y - a.height, a.x + a.width, window.height - a.y)
    boxes["statusbar"] = (0, window.height - 24, window.width, window.height)
    boxes = {k: v for k, v in boxes.items() if k in parts}
    code = ("import sys, json; from PIL import ImageGrab\n"
            "img = ImageGrab.grab(xdisplay=sys.argv[1])\n"
            "for label, box in json.loads(sys.argv[3]).items():\n"
            "    img.crop(tuple(box)).save(f'{sys.argv[2]}_{label}.png')\n")
    base = os.path.join(artifacts, name)
    proc = subprocess.run([os.environ["OPD_GRAB_PYTHON"], "-c", code, os.environ["DISPLAY"], base, json.dumps(boxes)],
                          capture_output=True, text=True, timeout=60)
    if proc.returncode != 0:
        log(f"screenshot {name} failed: {proc.stderr[-500:]}")
    else:
        results["screenshots"] += [f"{base}_{label}.png" for label in boxes]
        log(f"screenshot {name}")


def job_kind() -> str:
    return "NONE" if jobs.running["job"] is None else bpy.context.scene.opd.job


def opd_keys(name: str = "Suzanne") -> list[str]:
    keys = bpy.data.objects[name].data.shape_keys
    return [kb.name for kb in keys.key_blocks if kb.name.startswith("OPD.")] if keys else []


def snapshot() -> str:
    o = bpy.data.objects["Suzanne"]
    h = hashlib.sha256()
    keys = o.data.shape_keys
    for kb in (keys.key_blocks if keys else []):
        h.update(kb.name.encode())
        co = [0.0] * (3 * len(kb.data))
        kb.data.foreach_get("co", co)
        h.update(repr(co).encode())
    h.update(repr([(m.name, m.type) for m in o.modifiers]).encode())
    return h.hexdigest()


def watch(kind: str, until: Callable[[], bool], timeout: float, every: float = 0.1) -> Iterator[float]:
    """Yield timer waits until ``until()``; collect the status texts of the running job."""
    seen = results["statuses"].setdefault(kind, [])
    end = time.perf_counter() + timeout
    while not until():
        status = bpy.context.scene.opd.status
        if status and (not seen or seen[-1] != status):
            seen.append(status)
        if time.perf_counter() > end:
            raise TimeoutError(f"{kind}: still not done after {timeout:.0f} s; last status {status!r}")
        yield every


# ------------------------------------------------------------------ the session
def session() -> Iterator[float]:
    frame_view()
    yield 1.0
    yield from shots("01_start", panel_scrolls=(6, 12, 18))

    # --- Generate: modal, with a status, then the preview --------------------------------
    t = time.perf_counter()
    press("F5")
    yield 0.05
    results["timings"]["generate_modal_started"] = job_kind() == "GENERATE"
    shot = False
    for wait in watch("generate", lambda: job_kind() == "NONE" and time.perf_counter() - t > 0.3, 120):
        if not shot and jobs.running["job"] is not None and hasattr(jobs.running["job"], "done_count") and \
                bpy.context.scene.opd.status.startswith("Generating"):
            yield 0.3  # let the status be drawn
            grab("02_generating")
            shot = True
        yield wait
    results["timings"]["generate_s"] = time.perf_counter() - t
    yield 0.5

    def generated() -> str:
        o = bpy.data.objects["Suzanne"]
        prev = particle_preview.preview_object(o)
        assert results["timings"]["generate_modal_started"], "Generate did not run as a modal job"
        assert o.opd.particle_count > 0, "no particles"
        assert prev is not None and len(prev.data.vertices) == 3 * o.opd.particle_count
        assert o.opd.show_preview and prev.show_in_front
        assert tuple(prev.users_collection) == tuple(o.users_collection)
        seen = results["statuses"].get("generate", [])
        assert any(s.startswith("Generating Suzanne") for s in seen), seen
        return f"{o.opd.particle_count} particles in {results['timings']['generate_s']:.1f} s; statuses {seen}"

    record("generate_is_modal_and_shows_the_preview", generated)
    yield from shots("03_generated", panel_scrolls=(6,))
    scroll(properties, 14)  # the Cache panel in view, to see the bake's progress bar in it

    # a crashed Blender's work folder, and a running bake's (held by the test process)
    stale = os.environ.get("OPD_TEST_STALE_DIR", "")

    # --- Bake: modal with its timer, progress, compile phase, frames ---------------------
    t = time.perf_counter()
    press("F6")
    first_frame = None
    shot = False
    job_ref: list[Any] = []
    for wait in watch("bake", lambda: job_kind() == "NONE" and time.perf_counter() - t > 0.3, 400):
        job = jobs.running["job"]
        if job is not None and hasattr(job, "clock") and not job_ref:
            job_ref.append(job)
        status = bpy.context.scene.opd.status
        if first_frame is None and status.startswith("Frame "):
            first_frame = time.perf_counter() - t
        if not shot and status.startswith("Frame ") and job is not None and job.clock.frame >= 6:
            yield 0.25  # let the status be drawn
            grab("04_baking")
            shot = True
        yield wait
    results["timings"]["bake_s"] = time.perf_counter() - t
    results["timings"]["first_frame_s"] = first_frame
    job = job_ref[0] if job_ref else None
    if job is not None and job.result is not None:
        results["timings"]["compile_s"] = job.result.totals.get("compile_s")
        results["timings"]["compile_estimate_s"] = job.compile_estimate
        results["timings"]["compile_cached"] = job.compile_cached
        results["timings"]["frames_per_s"] = job.result.totals.get("frames_per_s")
    yield 0.5
    first_bake = snapshot()

    def baked() -> str:
        o = bpy.data.objects["Suzanne"]
        assert job is not None, "the bake never ran as a modal job"
        assert opd_keys() == [f"OPD.{f:05d}" for f in range(1, 37)], opd_keys()[:3]
        assert "reused from Generate" in o.opd.last_report, o.opd.last_report
        seen = results["statuses"].get("bake", [])
        assert seen and seen[0] == "Preparing...", seen[:3]
        # the compile (or the cache's load) phase: shown while it lasts, which with a warm
        # cache can be shorter than the poll, so the job's own record of its phases says it ran
        assert "compiling" in job.phases, job.phases
        assert any(s.startswith(("Compiling solver", "Loading solver")) for s in seen) or (
            job.result is not None and job.result.totals.get("compile_s", 1.0) < 0.5), seen
        assert any(s.startswith("Frame ") and "fps" in s and "left" in s for s in seen), seen
        prev = particle_preview.preview_object(o)
        assert prev.data.shape_keys is not None and len(prev.data.shape_keys.key_blocks) == 37
        return o.opd.last_report

    record("bake_is_modal_with_phases_and_progress", baked)

    def eta_from_frames_only() -> str:
        # the rate shown is the frames' own: compile and set-up are not in it
        seen = [s for s in results["statuses"].get("bake", []) if s.startswith("Frame ") and "fps" in s]
        rates = sorted(float(s.split(" · ")[1].split()[0]) for s in seen)
        bake_s = results["timings"]["bake_s"]
        whole = 36 / bake_s
        assert rates, seen
        shown = rates[len(rates) // 2]
        # the whole wait includes the set-up and the compile: the shown rate is above it by as
        # much as they took (with a warm cache next to nothing: then within the noise of the
        # shared cores, whose load moves a rate by 10 %)
        setup = results["timings"].get("first_frame_s") or 0.0
        assert shown > 0.9 * whole, f"rates {rates} vs the whole bake's {whole:.2f} frames/s"
        if setup > 0.3 * bake_s:
            assert shown > whole, f"rates {rates} vs {whole:.2f} frames/s with {setup:.1f} s of set-up"
        return f"shown {shown:.1f} fps against {whole:.2f} frames/s over the whole wait"

    record("frames_per_second_excludes_the_compile", eta_from_frames_only)

    def stale_cleaned() -> str:
        assert stale, "the test gave no stale folder"
        assert not os.path.exists(stale), f"{stale} (a crashed bake's folder) is still there"
        live = os.environ["OPD_TEST_LIVE_DIR"]
        assert os.path.isdir(live), f"{live} (a running bake's folder) was removed"
        left = [p for p in os.listdir(tempfile.gettempdir()) if p.startswith("opd_bake_")]
        assert left == [os.path.basename(live)], left
        return "stale removed, live kept, own removed"

    record("stale_bake_folders_are_cleaned_and_live_ones_kept", stale_cleaned)

    bpy.context.scene.frame_set(36)
    yield from shots("05_baked_last_frame")

    def preview_follows() -> str:
        o = bpy.data.objects["Suzanne"]
        prev = particle_preview.preview_object(o)
        dg = bpy.context.evaluated_depsgraph_get()
        centres = [tuple(i.matrix_world.translation) for i in dg.object_instances
                   if i.is_instance and i.parent is not None and i.parent.original == prev]
        lowest = min(c[2] for c in centres)
        rest = min(v.co.z for v in prev.data.vertices[: o.opd.particle_count])
        assert len(centres) == o.opd.particle_count
        assert lowest < rest - 0.2, f"the preview did not fall with the body ({lowest:.2f} vs {rest:.2f} at rest)"
        return f"{len(centres)} ellipsoids, lowest centre {rest:.2f} m at rest, {lowest:.2f} m at frame 36"

    record("preview_follows_the_bake", preview_follows)
    bpy.context.scene.frame_set(1)
    yield 0.3

    # --- Undo and redo the bake (Ctrl+Z over the viewport) -------------------------------
    press("Z", over=view3d, ctrl=True)
    yield 1.0
    undone = opd_keys()
    press("Z", over=view3d, ctrl=True, shift=True)
    yield 1.0

    def undo_redo() -> str:
        assert undone == [], f"Ctrl+Z left {len(undone)} OPD keys"
        assert snapshot() == first_bake, "Ctrl+Shift+Z did not bring the bake back"
        return "undo removed the bake, redo restored it"

    record("undo_and_redo_the_bake", undo_redo)

    # --- A second bake, cancelled with Esc mid-frames ------------------------------------
    t = time.perf_counter()
    press("F6")
    escaped = None
    for wait in watch("bake_cancelled", lambda: job_kind() == "NONE" and time.perf_counter() - t > 0.3, 300):
        job = jobs.running["job"]
        if escaped is None and job is not None and hasattr(job, "clock") and job.clock.frame >= 4:
            hover(view3d)  # Esc works wherever the mouse is
            event("ESC", "PRESS")
            event("ESC", "RELEASE")
            escaped = time.perf_counter()
        yield wait
    results["timings"]["cancel_latency_s"] = None if escaped is None else time.perf_counter() - escaped
    yield 0.5

    def cancelled() -> str:
        assert escaped is not None, "the second bake never reached its frames"
        assert snapshot() == first_bake, "the cancelled bake changed the object"
        assert results["timings"]["cancel_latency_s"] < 5.0, results["timings"]["cancel_latency_s"]
        left = [p for p in os.listdir(tempfile.gettempdir()) if p.startswith("opd_bake_")]
        assert left == [os.path.basename(os.environ["OPD_TEST_LIVE_DIR"])], left
        return f"unchanged; the job ended {results['timings']['cancel_latency_s']:.2f} s after Esc"

    record("esc_cancels_a_bake_and_changes_nothing", cancelled)
    yield from shots("06_cancelled")

    # --- Free Bake ------------------------------------------------------------------------
    press("F7")
    yield 0.5

    def freed() -> str:
        o = bpy.data.objects["Suzanne"]
        assert opd_keys() == [], opd_keys()[:3]
        prev = particle_preview.preview_object(o)
        assert prev is not None and prev.data.shape_keys is None, "the preview kept its motion"
        assert [m.name for m in o.modifiers] == ["UserBevel"], [m.name for m in o.modifiers]
        assert o.opd.particle_count > 0, "free bake must keep the particles"
        return "keys and preview motion gone, particles kept"

    record("free_bake_removes_the_bake", freed)
    scroll(properties, -30)
    yield from shots("07_freed")

    # --- The quality report, modal too (a tiny sweep: 4 frames, 1 and 2 substeps) ----------
    s = bpy.context.scene.opd
    s.report_frames, s.report_max_substeps, s.report_max_iterations, s.report_tolerance = 4, 2, 1, 0.5
    t = time.perf_counter()
    press("F8")
    for wait in watch("report", lambda: job_kind() == "NONE" and time.perf_counter() - t > 0.3, 300):
        yield wait
    results["timings"]["report_s"] = time.perf_counter() - t

    def reported() -> str:
        doc = json.loads(bpy.context.scene.opd.report_json or "{}")
        assert [r["label"] for r in doc.get("rows", [])] == ["1s×1i", "2s×1i"], doc
        seen = results["statuses"].get("report", [])
        assert seen and seen[0] == "Preparing..." and len(seen) > 1, seen
        return f"{len(doc['rows'])} rows in {results['timings']['report_s']:.1f} s; statuses {seen}"

    record("quality_report_is_modal", reported)
    yield from shots("08_report")

    # --- The sidebar's OPD tab: click down the tab strip at the sidebar's right edge until the
    # OPD panels draw (Blender 3.4 has no API for the active tab; a draw hook tells)
    panels = importlib.import_module("opd.panels")
    drawn: list[bool] = []
    original_draw = panels.OPD_PT_sidebar_object.draw

    def spy(self: Any, context: Any) -> None:
        drawn.append(True)
        original_draw(self, context)

    panels.OPD_PT_sidebar_object.draw = spy
    sidebar = next(r for r in view3d.regions if r.type == "UI")
    for offset in range(20, min(sidebar.height, 400), 15):
        mouse[:] = [sidebar.x + sidebar.width - 8, sidebar.y + sidebar.height - offset]
        event("MOUSEMOVE", "NOTHING")
        event("LEFTMOUSE", "PRESS")
        event("LEFTMOUSE", "RELEASE")
        drawn.clear()
        yield 0.3
        if drawn:
            break
    panels.OPD_PT_sidebar_object.draw = original_draw
    results["timings"]["sidebar_tab_found"] = bool(drawn)
    yield from shots("08_sidebar")

    # --- A collider's panels: friction only, no bake buttons for it ----------------------
    mesh = bpy.data.meshes.new("Ramp")
    mesh.from_pydata([(-2, -2, 0.1), (2, -2, 0.1), (2, 2, 0.4), (-2, 2, 0.4)], [], [(0, 1, 2, 3)])
    ramp = bpy.data.objects.new("Ramp", mesh)
    bpy.context.scene.collection.objects.link(ramp)  # (undo replaced the scene: no old references)
    ramp.opd.role = "COLLIDER"
    bpy.data.objects["Suzanne"].select_set(False)
    bpy.context.view_layer.objects.active = ramp
    ramp.select_set(True)
    yield from shots("09_collider", panel_scrolls=(8,))

    def collider_panels() -> str:
        panels = importlib.import_module("opd.panels")
        shown = [t.key for t in panels.OBJECT_TOPICS if t.poll(bpy.context)]
        assert shown == ["collision"], shown
        assert not panels._poll_soft(bpy.context), "scene panels (with Bake) shown for a collider"
        return f"collider shows {shown}"

    record("a_collider_gets_collision_only", collider_panels)
    finish()
    bpy.ops.wm.quit_blender()


steps = session()


def tick() -> float | None:
    try:
        return next(steps)
    except StopIteration:
        return None
    except Exception:  # noqa: BLE001 - a broken session must still end and say why
        results["checks"]["session"] = {"ok": False, "detail": traceback.format_exc()}
        finish()
        os._exit(0)


bpy.app.timers.register(tick, first_interval=1.0)
