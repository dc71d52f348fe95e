"""The bake driver: scene → graphs → frames → skinned vertex caches on disk.

:func:`bake` runs four phases around the compiled solver step (the umap shape: progress,
cancel and checkpoints come for free between frames):

1. **prepare** (:mod:`.prepare`): particle graphs (given, cached or generated), skinning
   weights, the solver model, the initial state (or the checkpoint's), the compiled kernels;
2. **open the outputs** (:mod:`.outputs`): new streams in the work folder, or the checkpoint's
   cut back to its frames;
3. **run the frames**: ``scene.frame_start`` is the initial state (skinned, so the first cache
   frame equals the input mesh to round-off); every later frame is one ``Simulator.step``,
   skinned and streamed straight to disk, so memory does not grow with the frame count;
4. **publish**: the caches, then ``bake.json`` last.

A cancel (``cancel()`` returning True is checked before every frame, so it acts within one
frame) or an exception rolls the outputs back and leaves the output folder as it was; only a
committed checkpoint survives, for ``resume=True``. When the stability guard stops the bake,
the frames before it are published and :attr:`BakeResult.guard` holds the error.
"""

from __future__ import annotations

import os
import platform
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .. import __version__
from ..checkpoint import Checkpoint, load_checkpoint
from ..errors import BakeCancelled, InputError, StabilityError
from ..scene import Scene
from ..skinning import METHODS
from .outputs import WORK_DIR, BakeOutputs, discard_work, jsonable
from .prepare import Prepared, prepare

STAT_FIELDS = ("max_speed", "max_penetration", "shape_residual", "kinetic_energy", "potential_energy")

ProgressFn = Callable[[int, int, float, float], None]


@dataclass
class BakeResult:
    """What :func:`bake` produced.

    Attributes
    ----------
    frames_done : int
        Frames in the caches (the initial frame included).
    frames_requested : int
        ``scene.frame_count``.
    pc2_paths : dict[str, Path]
        Body name → its PC2 file.
    bake_json, particles_npz : Path
    warnings : list[str]
        Generator and bake warnings.
    guard : StabilityError or None
        Set when the stability guard stopped the bake early.
    wall_time : float
        Seconds for the whole call.
    resumed_from : int or None
        Frames taken from a checkpoint.
    """

    frames_done: int
    pc2_paths: dict[str, Path]
    bake_json: Path
    warnings: list[str] = field(default_factory=list)
    guard: StabilityError | None = None
    frames_requested: int = 0
    particles_npz: Path | None = None
    wall_time: float = 0.0
    resumed_from: int | None = None
    out_dir: Path | None = None
    totals: dict[str, Any] = field(default_factory=dict)


def bake(
    scene: Scene,
    out_dir: str | os.PathLike[str],
    *,
    progress: ProgressFn | None = None,
    cancel: Callable[[], bool] | None = None,
    checkpoint_every: int = 0,
    resume: bool = False,
    skinning: str | None = None,
    log: Callable[[str], None] | None = None,
) -> BakeResult:
    """Bake ``scene`` into ``out_dir`` (see :mod:`.outputs` for the files).

    Parameters
    ----------
    scene : Scene
    out_dir : path-like
        Output folder (created if needed). Existing outputs are replaced only when the bake ends.
    progress : callable(frames_done, total, elapsed_s, remaining_s), optional
        Called after every frame.
    cancel : callable() -> bool, optional
        Polled before every frame (and between the set-up phases); True stops the bake and
        raises :class:`BakeCancelled`.
    checkpoint_every : int
        Save the solver state every N frames (0: never) so ``resume=True`` can continue.
    resume : bool
        Continue from the checkpoint in ``out_dir`` if there is one for the same scene (the
        frame count may differ); the result is bit-identical to an uninterrupted bake.
    skinning : "lbs" | "dqs" | None
        Overrides ``scene.skinning.method``.
    log : callable(str), optional
        Receives progress messages for the phases before the frames.

    Raises
    ------
    BakeCancelled
        ``cancel()`` returned True; the output folder is as it was (plus a checkpoint, if any).
    OPDError
        Bad scene or unreadable checkpoint.
    """
    t_start = time.perf_counter()
    log = log or (lambda message: None)
    scene, method, checkpoint_every = _checked(scene, skinning, checkpoint_every)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"output folder {str(out)!r} is a file; give a folder")
    out.mkdir(parents=True, exist_ok=True)
    work = out / WORK_DIR
    fingerprint = f"{__version__}:{scene.fingerprint()}"  # a new OPD version starts over
    bake_warnings: list[str] = []
    ckpt = _checkpoint_to_resume(work, fingerprint, resume, scene.frame_count, bake_warnings)
    work.mkdir(parents=True, exist_ok=True)

    def check_cancel(where: str) -> None:
        if cancel is not None and cancel():
            raise BakeCancelled(
                f"bake cancelled {where}; the output folder {str(out)!r} was left as it was"
            )

    outputs: BakeOutputs | None = None
    try:
        # ---- 1. prepare
        prepared = prepare(scene, work=work, reuse_graphs=ckpt is not None, log=log,
                           check_cancel=check_cancel)
        bake_warnings.extend(prepared.warnings)
        from ..solver import Simulator, State

        state = State.load(ckpt.state_path) if ckpt is not None else prepared.rest_state()
        sim = Simulator(prepared.model, scene.solver)
        if ckpt is not None and "fracture" in ckpt.extra:  # the pieces at the checkpoint
            sim.restore_fracture(ckpt.extra["fracture"])
        log("compiling the solver")
        compile_s = float(sim.compile() or 0.0)
        check_cancel("before the first frame")
        # ---- 2. open the outputs
        outputs = BakeOutputs(out, work, prepared, method, ckpt)
        outputs.follow_pieces(sim.model)
        # ---- 3. run the frames
        run = _run_frames(scene, sim, state, outputs, fingerprint, checkpoint_every, progress,
                          check_cancel, t_start)
        # ---- 4. publish
        return _publish(scene, prepared, outputs, run, method, checkpoint_every, fingerprint,
                        ckpt, bake_warnings, compile_s, t_start, out)
    except BaseException:
        if outputs is not None:
            outputs.rollback()
        else:
            discard_work(work)
        raise


@dataclass
class _Run:
    """What the frames phase did."""

    guard: StabilityError | None
    stepped: int
    start_done: int
    t_frames: float
    fracture: list[dict[str, Any]] | None = None


def _checked(scene: Any, skinning: str | None, checkpoint_every: Any) -> tuple[Scene, str, int]:
    from ..validate import integer

    if not isinstance(scene, Scene):
        raise InputError(f"bake: scene must be a Scene, got {type(scene).__name__}")
    checkpoint_every = integer("checkpoint_every", checkpoint_every)
    if checkpoint_every < 0:
        raise InputError(f"checkpoint_every = {checkpoint_every} must be >= 0 (0 = no checkpoints)")
    method = skinning or scene.skinning.method
    if method not in METHODS:
        raise InputError(f"skinning = {method!r} is not one of {METHODS}; use 'lbs' or 'dqs'")
    # the method is part of the checkpoint's fingerprint
    return scene.with_overrides(skinning=method), method, checkpoint_every


def _checkpoint_to_resume(work: Path, fingerprint: str, resume: bool, total: int,
                          bake_warnings: list[str]) -> Checkpoint | None:
    """The checkpoint to continue from, or None (then any old work folder goes)."""
    ckpt = None
    if resume:
        ckpt = load_checkpoint(work, fingerprint)
        if ckpt is None:
            bake_warnings.append("no checkpoint to resume from; baked from the first frame")
        elif ckpt.frames_done > total:
            raise InputError(
                f"the checkpoint holds {ckpt.frames_done} frames, more than the {total} asked for; "
                f"ask for at least {ckpt.frames_done} frames or bake without --resume"
            )
    if ckpt is None and work.exists():
        shutil.rmtree(work)
    return ckpt


def _run_frames(scene: Scene, sim, state, outputs: BakeOutputs, fingerprint: str,
                checkpoint_every: int, progress: ProgressFn | None,
                check_cancel: Callable[[str], None], t_start: float) -> _Run:
    total = scene.frame_count
    if outputs.frames_done == 0:
        zero = {name: 0.0 for name in STAT_FIELDS}
        outputs.write_frame(state, {**zero, "step_s": 0.0, "guard_events": [], "initial": True,
                                    "frame": scene.frame_start}, time.perf_counter())
        if progress:
            progress(outputs.frames_done, total, time.perf_counter() - t_start, 0.0)
    guard: StabilityError | None = None
    t_frames = time.perf_counter()
    stepped = 0
    start_done = outputs.frames_done
    fracture = sim.model.uses_fracture
    while outputs.frames_done < total:
        check_cancel(f"after {outputs.frames_done} of {total} frames")
        frame_number = scene.frame_start + outputs.frames_done
        t = time.perf_counter()
        breaks = len(sim.breaks)
        try:
            stats = sim.step(state, frame_number)
        except StabilityError as exc:
            guard = exc
            if getattr(exc, "frame", -1) in (-1, None):
                exc.frame = frame_number
            break
        if len(sim.breaks) > breaks:  # a body broke: its vertices follow its pieces
            outputs.follow_pieces(sim.model)
        step_s = time.perf_counter() - t
        outputs.write_frame(state, {**_stats_dict(stats), "step_s": step_s, "frame": frame_number}, t)
        stepped += 1
        done = outputs.frames_done
        if checkpoint_every and (done - 1) % checkpoint_every == 0 and done < total:
            outputs.checkpoint(fingerprint, state,
                               {"fracture": sim.fracture_record()} if fracture else None)
        if progress:
            elapsed = time.perf_counter() - t_start
            rate = (time.perf_counter() - t_frames) / max(stepped, 1)
            progress(done, total, elapsed, rate * (total - done))
    return _Run(guard, stepped, start_done, t_frames,
                fracture_json(scene, sim, outputs) if fracture else None)


def fracture_json(scene: Scene, sim, outputs: BakeOutputs) -> list[dict[str, Any]]:
    """Per breakable body: its pieces (particles and vertices of each) and its breaks (the
    frame, substep and edges of each), for ``bake.json``."""
    from ..solver.fracture import pieces

    out = []
    model = sim.model
    for k, body in enumerate(scene.bodies):
        if not body.material.breakable:
            continue
        graph = model.graphs[k]
        piece_of_vertex = graph.body[outputs.weights[k].indices[:, 0]]
        out.append({
            "name": body.name,
            "pieces": graph.body_count,
            "piece_particles": [int(p.size) for p in pieces(graph.body)],
            "piece_vertices": np.bincount(piece_of_vertex, minlength=graph.body_count).tolist(),
            "broken_edges": int(sum(p.shape[0] for p in sim.broken_edges.get(k, []))),
            "break_frames": sorted({b["frame"] for b in sim.breaks if b["object"] == k}),
            "breaks": [{"frame": b["frame"], "substep": b["substep"], "edges": b["edges"]}
                       for b in sim.breaks if b["object"] == k],
        })
    return out


def _publish(scene: Scene, prepared: Prepared, outputs: BakeOutputs, run: _Run, method: str,
             checkpoint_every: int, fingerprint: str, ckpt: Checkpoint | None,
             bake_warnings: list[str], compile_s: float, t_start: float, out: Path) -> BakeResult:
    outputs.close_streams()
    totals = _totals(outputs.stats_path())
    pc2_paths, particles = outputs.publish_caches()
    wall = time.perf_counter() - t_start
    done, total = outputs.frames_done, scene.frame_count
    totals.update({
        "frames_done": done, "frames_requested": total, "wall_s": wall,
        "generate_s": prepared.generate_s, "skinning_weights_s": prepared.weights_s,
        "compile_s": compile_s, "frames_s": time.perf_counter() - run.t_frames,
        "particles": int(outputs.offsets[-1]),
        "vertices": int(sum(b.vertices.shape[0] for b in scene.bodies)),
    })
    if done > run.start_done or ckpt is None:
        totals["frames_per_s"] = run.stepped / max(time.perf_counter() - run.t_frames, 1e-12)
    guard = run.guard
    header = {
        "format": "opd-bake-1",
        "status": "complete" if guard is None else "stopped by the stability guard",
        "scene": scene.source or None,
        "fingerprint": fingerprint,
        "versions": _versions(),
        "settings": _settings_json(prepared, method, checkpoint_every),
        "outputs": {"pc2": {n: p.name for n, p in pc2_paths.items()}, "particles": particles.name},
        "totals": totals,
        "guard": None if guard is None else {
            "message": str(guard), "frame": guard.frame, "body": guard.body, "particle": guard.particle,
        },
        "warnings": bake_warnings,
        "resumed_from": None if ckpt is None else ckpt.frames_done,
    }
    if run.fracture is not None:
        header["fracture"] = run.fracture
    bake_json = outputs.publish_manifest(header)
    return BakeResult(
        frames_done=done, pc2_paths=pc2_paths, bake_json=bake_json, warnings=bake_warnings,
        guard=guard, frames_requested=total, particles_npz=particles, wall_time=wall,
        resumed_from=None if ckpt is None else ckpt.frames_done, out_dir=out, totals=totals,
    )


def _versions() -> dict[str, str]:
    import numba

    return {
        "opd_core": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "platform": platform.platform(),
    }


def _stats_dict(stats: Any) -> dict[str, Any]:
    out: dict[str, Any] = {name: float(getattr(stats, name)) for name in STAT_FIELDS}
    out["guard_events"] = [str(e) for e in stats.guard_events]
    return out


def _totals(stats_path: Path) -> dict[str, Any]:
    """Maxima and sums over the per-frame statistics, read back from the stream."""
    import json

    out: dict[str, Any] = {"max_speed": 0.0, "max_penetration": 0.0, "max_shape_residual": 0.0,
                           "step_s": 0.0, "skin_write_s": 0.0, "guard_events": 0}
    with open(stats_path, "rb") as f:
        for line in f:
            rec = json.loads(line)
            for key, name in (("max_speed", "max_speed"), ("max_penetration", "max_penetration"),
                              ("max_shape_residual", "shape_residual")):
                v = rec.get(name)
                if isinstance(v, (int, float)):
                    out[key] = max(out[key], float(v))
            out["step_s"] += float(rec.get("step_s") or 0.0)
            out["skin_write_s"] += float(rec.get("skin_write_s") or 0.0)
            out["guard_events"] += len(rec.get("guard_events") or [])
    return out


def _settings_json(prepared: Prepared, method: str, checkpoint_every: int) -> dict[str, Any]:
    scene = prepared.scene
    bodies = []
    for body in scene.bodies:
        graph = body.graph
        bodies.append({
            "name": body.name,
            "vertices": int(body.vertices.shape[0]),
            "faces": int(body.faces.shape[0]),
            "particles": graph.particle_count,
            "graph": graph.summary(),
            "matrix_world": body.matrix_world.tolist(),
            "velocity": list(body.velocity),
            "angular_velocity": list(body.angular_velocity),
            "material": jsonable(body.material),
            "generator": jsonable(body.generator),
            "pinned_vertices": 0 if body.pin_vertices is None else int(body.pin_vertices.size),
            "source": body.source,
        })
    return {
        "solver": jsonable(scene.solver),
        "ground": jsonable(scene.ground),
        "frame_start": scene.frame_start,
        "frame_end": scene.frame_end,
        "skinning": {**jsonable(scene.skinning), "method": method},
        "checkpoint_every": checkpoint_every,
        "bodies": bodies,
        "colliders": [
            {"name": c.name, "vertices": int(c.vertices.shape[0]), "faces": int(c.faces.shape[0]),
             "static_friction": c.static_friction, "dynamic_friction": c.dynamic_friction}
            for c in scene.colliders
        ],
    }
