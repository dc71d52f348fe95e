"""One bake of some objects: prepared in the main thread, run in a worker thread (or in the main
thread when headless), applied in the main thread.

The worker touches no Blender data: it generates the particles that are not stored with their
objects yet (:mod:`.particles`; the ones Generate made are reused when nothing that shapes them
changed), then bakes the frozen core ``Scene`` into a temporary folder (:mod:`.workdirs`),
reporting its phase and progress through plain attributes and honouring ``cancel_requested``.
:meth:`BakeJob.apply` checks every cache before it changes anything, so a cancelled or failed
bake leaves every object as it was; it then writes the frames (:func:`.output.write_bake`), keeps
the particles with their objects and lets each object's particle preview follow the bake.
"""

from __future__ import annotations

import dataclasses
import json
import math
import threading
import time
from typing import Any, Callable

import bpy

from . import env, particles, progress, workdirs

#: Shape-key output above this size (MB of .blend) gets a warning recommending the point cache.
SHAPE_KEY_WARN_MB = 100.0
#: The core's phase messages (``bake(log=...)``) → this job's phase names.
CORE_PHASES = {"computing skinning weights": "weights", "compiling the solver": "compiling"}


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


def timings() -> progress.Timings:
    """This machine's measured phase times (a per-user JSON file)."""
    return progress.Timings(env.user_dir("stats") / "timings.json")


class BakeJob:
    """A bake of ``bodies`` (soft-body objects) over the scene's frame range.

    Raises the core's ``InputError`` when the scene cannot be baked as set up (the message names
    the objects and the fix), and :class:`~.env.MissingDependencyError` without numba.

    Attributes read by the UI while the worker runs: ``phase`` (``"preparing"``, ``"generating"``,
    ``"weights"``, ``"compiling"``, ``"frames"``, ``"writing"``), ``phase_started``,
    ``generating`` (the body being generated), ``clock`` (:class:`~.progress.FrameClock`).
    """

    def __init__(self, context: Any, bodies: list[Any]) -> None:
        env.core()  # numpy, numba and the core first: scene_build needs numpy
        from . import evaluated, scene_build

        errors = env.core_module("errors")
        self.scene_name = context.scene.name
        self.body_names = [o.name for o in bodies]
        self.output = context.scene.opd.output
        # every body and collider as the animated scene shows it, over the bake's frames
        colliders = scene_build.collider_objects(context.scene)
        self.readings = scene_build.read(context.scene, bodies, colliders)
        self.outputs, self.notes = evaluated.output_choices(self.readings, self.body_names, self.output)
        self.blend_dir = ""
        cached = [n for n in self.body_names if self.outputs[n] == "POINT_CACHE"]
        if cached:
            if not bpy.data.filepath:
                forced = [n for n in cached if self.output != "POINT_CACHE"]
                why = (f"{', '.join(forced)}: {self.notes[forced[0]]}; that needs a saved .blend"
                       if forced else f"{', '.join(cached)}: point-cache output goes to //opd_cache/ next to "
                                      f"the .blend")
                raise errors.InputError(
                    f"{why}; save the .blend first" + ("" if forced else " or set Output to Shape Keys"))
            import os

            self.blend_dir = os.path.dirname(bpy.path.abspath("//"))
        # the particles: the stored ones where nothing that shapes them changed, else generated
        self.inputs = {o.name: scene_build.particle_inputs(o, self.readings[o.name]) for o in bodies}
        self.graphs: dict[str, Any] = {}
        for o in bodies:
            stored = particles.stored_graph(o, self.inputs[o.name].key)
            if stored is not None:
                self.graphs[o.name] = stored
        self.reused = [n for n in self.body_names if n in self.graphs]
        self.to_generate = [n for n in self.body_names if n not in self.graphs]
        specs = [scene_build.body_spec(o, self.inputs[o.name], self.graphs.get(o.name), self.readings[o.name])
                 for o in bodies]
        self.scene = scene_build.build_scene(context.scene, bodies, colliders, body_specs=specs,
                                             readings=self.readings)
        self.start_frame = int(context.scene.frame_start)
        self.total = int(context.scene.frame_end) - self.start_frame + 1
        self.clock = progress.FrameClock(self.total)
        self.cancel_requested = False
        self.result: Any = None
        self.error: BaseException | None = None
        self.first_compile = env.first_compile_pending()
        self.compile_cached = env.solver_cache_warm()
        # in a session that compiled already, only kernels no bake used yet are left: no estimate
        self.compile_estimate: float | None = (
            timings().compile_estimate(self.compile_cached) if self.first_compile else None)
        self.started = time.perf_counter()
        self.first_progress: float | None = None
        self.phase = "preparing"
        self.phase_started = self.started
        #: every phase the job went through, in order (a phase can be over between two redraws)
        self.phases = ["preparing"]
        self.generating = ""
        self.stale_removed = workdirs.clean_stale()  # folders of bakes a crash left behind
        self.workdir = workdirs.make()
        self.out_dir = str(self.workdir.path)
        self._thread: threading.Thread | None = None

    # worker side: no bpy here ------------------------------------------------------------
    def _set_phase(self, phase: str) -> None:
        self.phase, self.phase_started = phase, time.perf_counter()
        self.phases.append(phase)

    def _progress(self, frame: int, total: int, elapsed: float, remaining: float) -> None:
        now = time.perf_counter()
        if self.first_progress is None:
            self.first_progress = now - self.started
            self._set_phase("frames")
        self.clock.tick(int(frame), now)
        if frame >= total:
            self._set_phase("writing")

    @property
    def frame(self) -> int:
        return self.clock.frame

    def _generate_missing(self) -> None:
        from . import scene_build

        bodies = []
        for body in self.scene.bodies:
            if body.graph is None:
                self.generating = body.name
                self._set_phase("generating")
                if self.cancel_requested:
                    raise env.core_module("errors").BakeCancelled("bake cancelled while generating the particles")
                graph = scene_build.generate(self.inputs[body.name])
                self.graphs[body.name] = graph
                body = dataclasses.replace(body, graph=graph)
            bodies.append(body)
        self.scene = dataclasses.replace(self.scene, bodies=tuple(bodies))
        self.generating = ""

    def run(self, progress_fn: Callable[[int, int, float, float], None] | None = None,
            log: Callable[[str], None] | None = None) -> None:
        """Bake (blocking); whatever it raises is kept in ``self.error`` for :meth:`apply`."""
        bake_mod = env.core_module("bake")

        def on_log(message: str) -> None:
            self._set_phase(CORE_PHASES.get(message, self.phase))
            if log is not None:
                log(message)

        def on_progress(frame: int, total: int, elapsed: float, remaining: float) -> None:
            self._progress(frame, total, elapsed, remaining)
            if progress_fn is not None:
                progress_fn(frame, total, elapsed, remaining)

        try:
            if self.to_generate and log is not None:
                log(f"generating the particles of {', '.join(self.to_generate)}")
            self._generate_missing()
            self.result = bake_mod.bake(self.scene, self.out_dir, progress=on_progress,
                                       cancel=lambda: self.cancel_requested, log=on_log)
            compile_s = float(self.result.totals.get("compile_s", math.nan))
            if self.first_compile and math.isfinite(compile_s):
                timings().record_compile(self.compile_cached, compile_s)
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread, re-raised by apply()
            self.error = exc
        env.mark_compiled()
        env.forget_multiprocessing_main()

    def start(self) -> None:
        self._thread = threading.Thread(target=self.run, name="opd-bake", daemon=True)
        self._thread.start()

    def done(self) -> bool:
        return self._thread is not None and not self._thread.is_alive()

    def status(self) -> tuple[str, float]:
        """(what the job is doing, fraction of the frames done) for the panel and status bar."""
        fraction = self.clock.frame / max(self.total, 1)
        if self.cancel_requested:
            return "Cancelling...", fraction
        spent = time.perf_counter() - self.phase_started
        if self.phase == "generating":
            n = len(self.to_generate)
            which = f" ({self.to_generate.index(self.generating) + 1}/{n})" if n > 1 and self.generating in \
                self.to_generate else ""
            previous = self.inputs[self.generating].previous_seconds if self.generating in self.inputs else 0.0
            return (f"Generating {self.generating}{which} · "
                    f"{progress.waited(spent, previous or None)}", 0.0)
        if self.phase == "weights":
            return f"Skinning weights · {progress.format_seconds(spent)}", 0.0
        if self.phase == "compiling":
            verb = "Loading solver" if self.compile_cached or not self.first_compile else "Compiling solver"
            return f"{verb} · {progress.waited(spent, self.compile_estimate)}", 0.0
        if self.phase == "frames":
            return self.clock.text(), fraction
        if self.phase == "writing":
            return f"Writing the caches · {progress.format_seconds(spent)}", 1.0
        return "Preparing...", 0.0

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
        from . import convert, evaluated, output, particle_preview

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
        frames = env.core_module("bake").load_particles(result.particles_npz)
        motions = {name: particle_preview.motion(frames, k) for k, name in enumerate(self.body_names)}
        counts = _particle_counts(getattr(result, "bake_json", None))
        lines = []
        for k, (name, (path, data)) in enumerate(caches.items()):
            obj = bpy.data.objects[name]
            start = int(round(data.start_frame))
            mode = self.outputs[name]
            positions = data.positions
            moving = self.readings[name].output_matrices()
            if moving is not None:  # a deforming body whose object moves too
                positions = evaluated.frames_in_moving_space(positions, moving)
                if mode == "POINT_CACHE":
                    path = str(pc2.write_pc2(self.workdir.path / f"moving-{k}.pc2", positions, float(start)))
            output.write_bake(obj, mode, path, positions, start, self.blend_dir,
                              index=evaluated.cache_index(obj))
            inputs = self.inputs[name]
            if name in self.to_generate:
                particles.store_graph(obj, self.graphs[name], inputs.key, inputs.panel)
            self._write_preview_motion(obj, self.graphs[name], motions[name], start, k)
            if name in counts:
                obj.opd.particle_count = counts[name]
            obj.opd.bake_frame_start = start
            obj.opd.bake_seconds = float(result.wall_time)
            how = "reused from Generate" if name in self.reused else "generated"
            summary = (f"{name}: baked frames {start}-{start + data.frame_count - 1} to "
                       + ("a point cache" if mode == "POINT_CACHE" else "shape keys")
                       + f" in {result.wall_time:.1f} s ({obj.opd.particle_count} particles, {how})"
                       + (f"; {self.notes[name]}" if name in self.notes else ""))
            obj.opd.last_report = summary
            lines.append(summary)
            cost = convert.shape_key_cost_mb(data.frame_count, data.vertex_count)
            if mode == "SHAPE_KEYS" and cost > SHAPE_KEY_WARN_MB:
                lines.append(f"warning: {name}: {data.frame_count} shape keys of {data.vertex_count} vertices add "
                             f"~{cost:.0f} MB to the .blend and make playback heavy; set Output to Point Cache")
        lines.extend(f"warning: {w}" for w in getattr(result, "warnings", []))
        return lines

    def _write_preview_motion(self, obj: Any, graph: Any, motion: Any, start: int, index: int) -> None:
        """Rebuild the particle preview of ``obj`` from the baked graph and let it play the bake
        (hidden if it is new: the artist did not ask to see it)."""
        from . import output, particle_preview

        pc2 = env.core_module("pc2")
        prev = particle_preview.write_preview(bpy.context, obj, graph, show=False)
        path = ""
        if self.output == "POINT_CACHE":
            path = str(pc2.write_pc2(self.workdir.path / f"preview-{index}.pc2", motion, float(start)))
        output.write_bake(prev, self.output, path, motion, start, self.blend_dir)

    def cleanup(self) -> None:
        self.workdir.remove()
