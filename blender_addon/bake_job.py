"""One bake of some objects: prepared in the main thread, run in a worker thread (or in the main
thread when headless), applied in the main thread.

The worker touches no Blender data: it bakes the frozen core ``Scene`` that :func:`BakeJob.__init__`
built into a temporary folder, reports progress through plain attributes and honours
``cancel_requested``. :meth:`BakeJob.apply` then checks every cache before it changes anything, so
a cancelled or failed bake leaves every object as it was; writing the frames is
:func:`.output.write_bake`'s.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import threading
import time
from typing import Any, Callable

import bpy

from . import env

#: Shape-key output above this size (MB of .blend) gets a warning recommending the point cache.
SHAPE_KEY_WARN_MB = 100.0


def _particle_counts(bake_json: Any) -> dict[str, int]:
    """{body name: particle count} from the core's bake.json (empty if it cannot be read)."""
    try:
        with open(bake_json, encoding="utf-8") as f:
            data = json.load(f)
    except (OSError, TypeError, ValueError):  # no file, no path, not JSON: counts stay as they were
        return {}
    tables = [data] + [v for v in data.values() if isinstance(v, dict)]
    for table in tables:
        bodies = table.get("bodies")
        if isinstance(bodies, list):
            return {b["name"]: int(b["particles"]) for b in bodies
                    if isinstance(b, dict) and "name" in b and "particles" in b}
    return {}


class BakeJob:
    """A bake of ``bodies`` (soft-body objects) over the scene's frame range.

    Raises the core's ``InputError`` when the scene cannot be baked as set up (the message names
    the objects and the fix), and :class:`~.env.MissingDependencyError` without numba.
    """

    def __init__(self, context: Any, bodies: list[Any]) -> None:
        env.core()  # numpy, numba and the core first: scene_build needs numpy
        from . import scene_build

        errors = env.core_module("errors")
        self.scene_name = context.scene.name
        self.body_names = [o.name for o in bodies]
        self.output = context.scene.opd.output
        self.blend_dir = ""
        if self.output == "POINT_CACHE":
            if not bpy.data.filepath:
                raise errors.InputError(
                    f"{', '.join(self.body_names)}: point-cache output goes to //opd_cache/ next to the .blend; "
                    f"save the .blend first or set Output to Shape Keys"
                )
            self.blend_dir = os.path.dirname(bpy.path.abspath("//"))
        self.scene = scene_build.build_scene(context.scene, bodies, scene_build.collider_objects(context.scene))
        self.total = int(context.scene.frame_end) - int(context.scene.frame_start) + 1
        self.frame = 0
        self.elapsed = 0.0
        self.remaining = float("nan")
        self.cancel_requested = False
        self.result: Any = None
        self.error: BaseException | None = None
        self.out_dir = tempfile.mkdtemp(prefix="opd_bake_")
        self.started = time.perf_counter()
        self.first_progress: float | None = None
        self.phase = "preparing"
        self._thread: threading.Thread | None = None

    # worker side: no bpy here ------------------------------------------------------------
    def _progress(self, frame: int, total: int, elapsed: float, remaining: float) -> None:
        if self.first_progress is None:
            self.first_progress = time.perf_counter() - self.started
        self.frame, self.total, self.elapsed, self.remaining = int(frame), int(total), float(elapsed), float(remaining)

    def run(self, progress: Callable[[int, int, float, float], None] | None = None,
            log: Callable[[str], None] | None = None) -> None:
        """Bake (blocking); whatever it raises is kept in ``self.error`` for :meth:`apply`."""
        bake_mod = env.core_module("bake")

        def on_log(message: str) -> None:
            self.phase = message
            if log is not None:
                log(message)

        def on_progress(frame: int, total: int, elapsed: float, remaining: float) -> None:
            self._progress(frame, total, elapsed, remaining)
            if progress is not None:
                progress(frame, total, elapsed, remaining)

        try:
            self.result = bake_mod.bake(self.scene, self.out_dir, progress=on_progress,
                                       cancel=lambda: self.cancel_requested, log=on_log)
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread, re-raised by apply()
            self.error = exc
        env.mark_compiled()
        env.forget_multiprocessing_main()

    def start(self) -> None:
        self._thread = threading.Thread(target=self.run, name="opd-bake", daemon=True)
        self._thread.start()

    def done(self) -> bool:
        return self._thread is not None and not self._thread.is_alive()

    # main-thread side ---------------------------------------------------------------------
    def cancelled(self) -> bool:
        errors = env.core_module("errors")
        if isinstance(self.error, errors.BakeCancelled):
            return True
        return self.cancel_requested and (self.result is None or self.result.frames_done < self.total)

    def apply(self) -> list[str]:
        """Write the bake into Blender (all or nothing); returns report lines.

        Re-raises what the worker raised: an ``OPDError`` for the user to fix, anything else as
        the bug it is.
        """
        from . import convert, output

        errors = env.core_module("errors")
        pc2 = env.core_module("pc2")
        if self.error is not None:
            raise self.error
        result = self.result
        if result.guard is not None:
            raise result.guard
        if result.frames_done < self.total:
            raise errors.OPDError(
                f"{', '.join(self.body_names)}: the bake stopped after {result.frames_done} of {self.total} frames; "
                f"nothing was written, bake again"
            )
        # read and check every cache before changing anything
        caches: dict[str, Any] = {}
        for name in self.body_names:
            obj: Any = bpy.data.objects.get(name)
            if obj is None or obj.type != "MESH":
                raise errors.OPDError(f"{name}: the object was deleted or renamed during the bake; bake again")
            path = result.pc2_paths.get(name)
            if path is None:
                raise errors.OPDError(f"{name}: the bake produced no cache for this object; bake again")
            data = pc2.read_pc2(path)
            convert.frames_to_positions(data.positions, len(obj.data.vertices), name)
            caches[name] = (path, data)
        particles = _particle_counts(getattr(result, "bake_json", None))
        lines = []
        for name, (path, data) in caches.items():
            obj = bpy.data.objects[name]
            start = int(round(data.start_frame))
            output.write_bake(obj, self.output, path, data.positions, start, self.blend_dir)
            if name in particles:
                obj.opd.particle_count = particles[name]
            summary = f"{name}: baked frames {start}-{start + data.frame_count - 1} to " + (
                "a point cache" if self.output == "POINT_CACHE" else "shape keys"
            ) + f" in {self.elapsed:.1f} s ({obj.opd.particle_count} particles)"
            obj.opd.last_report = summary
            lines.append(summary)
            cost = convert.shape_key_cost_mb(data.frame_count, data.vertex_count)
            if self.output == "SHAPE_KEYS" and cost > SHAPE_KEY_WARN_MB:
                lines.append(f"warning: {name}: {data.frame_count} shape keys of {data.vertex_count} vertices add "
                             f"~{cost:.0f} MB to the .blend and make playback heavy; set Output to Point Cache")
        lines.extend(f"warning: {w}" for w in getattr(result, "warnings", []))
        return lines

    def cleanup(self) -> None:
        shutil.rmtree(self.out_dir, ignore_errors=True)
