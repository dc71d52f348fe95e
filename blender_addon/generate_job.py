"""Generating the particles of some objects: inputs read in the main thread, the generator run in
a worker thread (or in the main thread when headless), the result stored and shown in the main
thread.

An object whose stored particles (:mod:`.particles`) were made from the same mesh, transform and
settings keeps them: the generator is deterministic, so running it again would only make the
artist wait for the same particles.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import bpy

from . import env, particles, progress


class GenerateJob:
    """Particles for ``objs`` (soft-body objects); same interface as :class:`.bake_job.BakeJob`."""

    def __init__(self, context: Any, objs: list[Any]) -> None:
        env.core()
        from . import scene_build

        self.body_names = [o.name for o in objs]
        from . import evaluated

        for o in objs:
            scene_build.check_mesh(o)
        readings = evaluated.read_start(context.scene, objs)  # at the start frame, as a bake reads them
        self.inputs = {o.name: scene_build.particle_inputs(o, readings[o.name]) for o in objs}
        self.graphs: dict[str, Any] = {}
        for o in objs:
            stored = particles.stored_graph(o, self.inputs[o.name].key)
            if stored is not None:
                self.graphs[o.name] = stored
        self.reused = [n for n in self.body_names if n in self.graphs]
        self.to_generate = [n for n in self.body_names if n not in self.graphs]
        self.cancel_requested = False
        self.error: BaseException | None = None
        self.generating = ""
        self.done_count = 0
        self.phase_started = time.perf_counter()
        self._thread: threading.Thread | None = None

    # worker side: no bpy here ------------------------------------------------------------
    def run(self) -> None:
        """Generate what is missing (blocking); an error is kept for :meth:`apply`."""
        from . import scene_build

        try:
            for name in self.to_generate:
                if self.cancel_requested:
                    return
                self.generating, self.phase_started = name, time.perf_counter()
                self.graphs[name] = scene_build.generate(self.inputs[name])
                self.done_count += 1
        except BaseException as exc:  # noqa: BLE001 - handed to the main thread, re-raised by apply()
            self.error = exc
        finally:
            self.generating = ""
            env.forget_multiprocessing_main()

    def start(self) -> None:
        self._thread = threading.Thread(target=self.run, name="opd-generate", daemon=True)
        self._thread.start()

    def done(self) -> bool:
        return self._thread is not None and not self._thread.is_alive()

    def status(self) -> tuple[str, float]:
        n = len(self.to_generate)
        fraction = self.done_count / max(n, 1)
        if self.cancel_requested:
            return "Cancelling after this object...", fraction
        name = self.generating
        if not name:
            return "Preparing...", fraction
        which = f" ({self.to_generate.index(name) + 1}/{n})" if n > 1 else ""
        previous = self.inputs[name].previous_seconds or None
        return f"Generating {name}{which} · {progress.waited(time.perf_counter() - self.phase_started, previous)}", \
            fraction

    # main-thread side ---------------------------------------------------------------------
    def cancelled(self) -> bool:
        return self.cancel_requested and self.error is None

    def apply(self) -> list[str]:
        """Store the new particles and show every object's preview; returns report lines."""
        from . import particle_preview

        errors = env.core_module("errors")
        if self.error is not None:
            raise self.error
        objs = {}
        for name in self.body_names:
            obj: Any = bpy.data.objects.get(name)
            if obj is None:
                raise errors.OPDError(f"{name}: the object was deleted or renamed while its particles were "
                                      f"generated; generate again")
            objs[name] = obj
        lines = []
        for name, obj in objs.items():
            graph = self.graphs[name]
            inputs = self.inputs[name]
            prev = particle_preview.preview_object(obj)
            if name in self.to_generate:
                particles.store_graph(obj, graph, inputs.key, inputs.panel)
                particle_preview.write_preview(bpy.context, obj, graph)
            elif prev is None:
                particle_preview.write_preview(bpy.context, obj, graph)
            # (a kept preview keeps its object and its baked motion; it is only shown)
            particle_preview.set_shown(obj, bpy.context.view_layer, True)
            pairs = graph.edge_count
            how = "unchanged, kept" if name in self.reused else f"{obj.opd.generate_seconds:.1f} s"
            lines.append(f"{name}: {graph.particle_count} particles, {pairs} neighbour pairs, "
                         f"{graph.body_count} bod{'y' if graph.body_count == 1 else 'ies'} ({how})")
            lines.extend(f"warning: {name}: {w}" for w in graph.meta.get("warnings", []))
        return lines

    def cleanup(self) -> None:
        pass
