"""One run of a sweep: bake the scene at one solver setting and measure it.

A run *is* a bake (:func:`opd_core.bake.bake` into a temporary folder), so the report measures
exactly what users get: the same solver, the same skinning, the same float32 PC2 output. The
particle graphs are generated once in :func:`prepare_scene` (the bake's own
:func:`opd_core.bake.prepare`) and attached to the scene, so every run, on any worker, simulates
the same particles.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from .grid import SolverSetting
from .metrics import VertexErrorAccumulator, combine_bodies


@dataclass
class PreparedScene:
    """A scene with its graphs generated, ready to be baked at any setting.

    Attributes
    ----------
    scene : Scene
        Bodies carry their world-space graph; the frame range is the report's.
    diagonals : list[float]
        Rest bounding-box diagonal of each body's mesh in its own coordinates (the PC2's), metres.
    max_spring_omega : float
        Stiffest soft material's goal-spring frequency ω₀ (rad/s; 0 when all bodies are rigid).
    """

    scene: Any
    name: str
    frames: int
    fps: float
    particle_count: int
    vertex_count: int
    diagonals: list[float]
    mean_radius: float
    max_spring_omega: float = 0.0


@dataclass
class RunResult:
    """What one setting gave: time, errors against the reference, and sanity statistics."""

    setting: SolverSetting
    seconds: float
    errors: dict[str, float]
    shape_residual: float
    max_penetration_rel: float
    energy_drift_rel: float
    guard_events: list[str]
    finite: bool
    frames: list[list[np.ndarray]] | None = field(default=None, repr=False)


def prepare_scene(scene: Any, frames: int | None) -> PreparedScene:
    """Prepare the scene once (:func:`opd_core.bake.prepare`: graphs, weights, model) and fix
    the frame range (``frames`` or the scene's)."""
    from ..bake import prepare
    from ..scene import Scene

    if not isinstance(scene, Scene):
        raise InputError(f"report: scene must be a Scene, got {type(scene).__name__}")
    if frames is not None:
        scene = scene.with_overrides(frames=frames)
    if scene.frame_count < 2:
        raise InputError(
            f"report: {scene.frame_count} frame is not enough to measure an error; ask for at "
            f"least 2 frames (--frames)"
        )
    diagonals = []
    for body in scene.bodies:
        extent = body.vertices.max(axis=0) - body.vertices.min(axis=0)
        diag = float(np.linalg.norm(extent))
        if not diag > 0:
            raise InputError(f"report: body {body.name!r} has a zero-size mesh; give it some extent")
        diagonals.append(diag)
    prepared = prepare(scene)
    scene = prepared.scene
    radii = np.concatenate([b.graph.radii for b in scene.bodies])
    name = Path(scene.source).stem if scene.source else "scene"
    return PreparedScene(
        scene=scene,
        name=name,
        frames=scene.frame_count,
        fps=float(scene.solver.fps),
        particle_count=int(sum(b.graph.particle_count for b in scene.bodies)),
        vertex_count=int(sum(b.vertices.shape[0] for b in scene.bodies)),
        diagonals=diagonals,
        mean_radius=float(np.cbrt(np.prod(radii, axis=1)).mean()),
        max_spring_omega=prepared.model.max_spring_omega(),
    )


def frame_errors(prepared: PreparedScene, frames: list[list[np.ndarray]],
                 reference: list[list[np.ndarray]]) -> dict[str, float]:
    """A run's errors against the reference's frames (both per frame, per body): the worst body's
    RMS and largest vertex error, at the last and at the worst frame, in % of its diagonal."""
    accs = [VertexErrorAccumulator(d) for d in prepared.diagonals]
    for k, ref in enumerate(reference):
        for b, acc in enumerate(accs):
            # A run the guard stopped early has no frame k: that is an infinite error.
            pos = frames[k][b] if k < len(frames) else np.full_like(ref[b], np.inf)
            acc.add(pos, ref[b])
    return combine_bodies([a.as_dict() for a in accs])


def run_setting(
    prepared: PreparedScene,
    setting: SolverSetting,
    reference: list[list[np.ndarray]] | None,
    repeats: int,
    keep_frames: bool,
) -> RunResult:
    """Bake ``prepared`` at ``setting`` ``repeats`` times; time = the fastest repeat's frames.

    The time is the solver steps plus skinning and writing of the frames (``step_s`` +
    ``skin_write_s`` in bake.json), so graph generation and JIT compilation are excluded.
    """
    from ..bake import bake
    from ..pc2 import read_pc2

    scene = prepared.scene.with_overrides(substeps=setting.substeps, iterations=setting.iterations)
    best = float("inf")
    with tempfile.TemporaryDirectory(prefix="opd-report-") as tmp:
        # Warm-up: a two-frame bake loads (or compiles) every kernel the timed bakes use, the
        # skinning ones included, so no repeat pays for JIT.
        bake(scene.with_overrides(frames=2), tmp)
        for _ in range(repeats):
            result = bake(scene, tmp)
            doc = json.loads(Path(result.bake_json).read_text())
            best = min(best, sum(f.get("step_s", 0.0) + f.get("skin_write_s", 0.0) for f in doc["frames"]))
        frames_per_body = [np.array(read_pc2(result.pc2_paths[b.name]).positions) for b in scene.bodies]
    per_frame = [[fb[k] for fb in frames_per_body] for k in range(result.frames_done)]
    finite = bool(all(np.isfinite(fb).all() for fb in frames_per_body)) and result.guard is None

    errors = {k: float("nan") for k in ("rms_last_pct", "max_last_pct", "rms_worst_pct", "max_worst_pct")}
    if reference is not None:
        errors = frame_errors(prepared, per_frame, reference)

    stats = doc["frames"]
    energy = np.array([f.get("kinetic_energy", 0.0) + f.get("potential_energy", 0.0) for f in stats[1:]])
    e0 = stats[1].get("kinetic_energy", 0.0) + stats[1].get("potential_energy", 0.0) if len(stats) > 1 else 0.0
    scale = max(abs(e0), float(np.abs(energy).max()) if energy.size else 0.0, 1e-300)
    drift = float((energy.max() - e0) / scale) if energy.size else 0.0
    guard_events = [e for f in stats for e in f.get("guard_events", [])]
    if result.guard is not None:
        guard_events.append(str(result.guard))
    return RunResult(
        setting=setting,
        seconds=best,
        errors=errors,
        shape_residual=float(max((f.get("shape_residual", 0.0) for f in stats), default=0.0)),
        max_penetration_rel=float(max((f.get("max_penetration", 0.0) for f in stats), default=0.0))
        / prepared.mean_radius,
        energy_drift_rel=drift,
        guard_events=guard_events,
        finite=finite,
        frames=per_frame if keep_frames else None,
    )
