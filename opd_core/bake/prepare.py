"""Phase 1 of a bake: a scene → particle graphs, skinning weights, the solver model.

:func:`prepare` is shared by the bake driver and the quality report (which prepares once and
bakes the prepared scene at every solver setting), so both simulate the same particles.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..graph import ParticleGraph
from ..scene import Scene
from ..skinning import SkinningWeights


@dataclass
class Prepared:
    """A scene ready to simulate.

    Attributes
    ----------
    scene : Scene
        The scene with every body's world-space graph attached (``body.graph``).
    weights : list[SkinningWeights]
        Per body: each vertex's particles and weights (rest pose, world space).
    to_local : list[ndarray]
        Per body: the (4, 4) inverse of its ``matrix_world`` (PC2 frames are object-local);
        :meth:`to_local_at` gives it per frame (a keyframed body's cache is in the local space
        of every frame's matrix, so the object's own animation is not applied twice).
    tracks : list[ParticleTrack or None]
        Per body: where its animation puts its particles (:mod:`opd_core.tracks`), or None.
    model : Model
        The solver model (pins from the bodies' pin vertices, colliders in world space).
    warnings : list[str]
        The generator's warnings, each naming its body.
    generate_s, weights_s : float
        Seconds spent generating (or loading) the graphs and computing the weights.
    """

    scene: Scene
    weights: list[SkinningWeights]
    to_local: list[np.ndarray]
    model: Any
    tracks: list[Any] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    generate_s: float = 0.0
    weights_s: float = 0.0

    @property
    def graphs(self) -> list[ParticleGraph]:
        return [body.graph for body in self.scene.bodies]

    def to_local_at(self, k: int, frame: float) -> np.ndarray:
        """World → body k's local coordinates at scene ``frame`` (4, 4)."""
        anim = self.scene.bodies[k].animation
        if anim is None or anim.matrix_world is None:
            return self.to_local[k]
        return np.linalg.inv(anim.matrix(frame))

    def rest_state(self):
        """The initial :class:`~opd_core.solver.State`: rest pose, the bodies' velocities (and
        the motion their animation has at the start frame, where they inherit it)."""
        from ..solver import State
        from ..tracks import start_motion

        lin = np.array([b.velocity for b in self.scene.bodies], dtype=np.float64).reshape(-1, 3)
        ang = np.array([b.angular_velocity for b in self.scene.bodies], dtype=np.float64).reshape(-1, 3)
        for k, (body, track) in enumerate(zip(self.scene.bodies, self.tracks)):
            if track is not None and body.inherit_velocity:
                v, w = start_motion(track, body.graph.m)
                lin[k] += v
                ang[k] += w
        return State.rest(self.model, velocity=lin, angular_velocity=ang)


def prepare(
    scene: Scene,
    *,
    work: Path | None = None,
    reuse_graphs: bool = False,
    log: Callable[[str], None] | None = None,
    check_cancel: Callable[[str], None] | None = None,
) -> Prepared:
    """Graphs, weights and model of ``scene``.

    A body's graph is the one it carries, else the one cached in ``work`` (``graph-<k>.npz``)
    when ``reuse_graphs`` (a resumed bake must simulate the particles it started with), else
    generated (and then cached in ``work``). ``check_cancel(where)`` is called after each body.
    """
    log = log or (lambda message: None)
    t0 = time.perf_counter()
    bodies, found = [], []
    for k, body in enumerate(scene.bodies):
        start = body.start_matrix(scene.frame_start)
        if start is not body.matrix_world:  # a keyframed body starts where its animation is
            body = dataclasses.replace(body, matrix_world=start)
        graph = _graph_for_body(body, work, k, reuse_graphs, log)
        bodies.append(body if body.graph is graph else dataclasses.replace(body, graph=graph))
        found += [f"{body.name}: {w}" for w in graph.meta.get("warnings", [])]
        if check_cancel is not None:
            check_cancel("while generating the particle graphs")
    scene = dataclasses.replace(scene, bodies=tuple(bodies))
    generate_s = time.perf_counter() - t0

    log("computing skinning weights")
    t0 = time.perf_counter()
    sk = scene.skinning
    weights = [SkinningWeights.from_graph(body.world_vertices(), body.graph,
                                          influences=sk.influences, falloff=sk.falloff)
               for body in scene.bodies]
    to_local = [np.linalg.inv(body.matrix_world) for body in scene.bodies]
    tracks = body_tracks(scene)
    weights_s = time.perf_counter() - t0
    return Prepared(scene, weights, to_local, build_model(scene, weights, tracks), tracks, found,
                    generate_s, weights_s)


def body_tracks(scene: Scene) -> list[Any]:
    """Per body of a scene whose bodies carry their graphs: its :class:`~opd_core.tracks.ParticleTrack`,
    or None without an animation."""
    from ..tracks import ParticleTrack

    fps = scene.solver.fps
    return [None if b.animation is None else
            ParticleTrack(b.animation, b.graph.x, b.graph.radii.max(axis=1), b.world_vertices(),
                          scene.frame_start, fps)
            for b in scene.bodies]


def build_model(scene: Scene, weights: list[SkinningWeights], tracks: list[Any] | None = None):
    """The solver :class:`~opd_core.solver.Model` of a scene whose bodies carry their graphs."""
    from ..solver import Model

    tracks = body_tracks(scene) if tracks is None else tracks
    return Model.build([b.graph for b in scene.bodies], [b.material for b in scene.bodies],
                       scene.solver, ground=scene.ground, pins=_pins(scene, weights, tracks),
                       colliders=_colliders(scene), goals=_goals(scene, tracks),
                       forces=scene.forces, break_weights=_break_weights(scene))


def _break_weights(scene: Scene) -> dict[int, Any] | None:
    """Per breakable body painted per vertex: its particles' break weights (the mean over
    their nearest vertices, as goal weights are)."""
    from ..tracks import particle_values

    out = {}
    for k, body in enumerate(scene.bodies):
        w = np.asarray(body.break_weights, dtype=np.float64)
        if not body.material.breakable or (w.ndim == 0 and float(w) == 1.0):
            continue
        g = body.graph
        out[k] = (float(w) if w.ndim == 0 else
                  np.clip(particle_values(w, g.x, g.radii.max(axis=1), body.world_vertices()), 0.0, 1.0))
    return out or None


def _goals(scene: Scene, tracks: list[Any]) -> dict[int, Any] | None:
    """Per body pulled towards its animation: its :class:`~opd_core.solver.Goal`."""
    from ..solver import Goal
    from ..tracks import particle_values

    goals = {}
    for k, (body, track) in enumerate(zip(scene.bodies, tracks)):
        if track is None or not body.uses_goals:
            continue
        w = np.asarray(body.goal_weights, dtype=np.float64)
        g = body.graph
        weights = (np.full(g.particle_count, float(w)) if w.ndim == 0 else
                   particle_values(w, g.x, g.radii.max(axis=1), body.world_vertices()))
        goals[k] = Goal(np.clip(weights, 0.0, 1.0), track, body.goal_stiffness, body.goal_damping)
    return goals or None


def _graph_for_body(body, work: Path | None, index: int, reuse: bool, log) -> ParticleGraph:
    """The world-space graph of ``body``: given, cached in the work folder, or generated."""
    cached = work / f"graph-{index}.npz" if work is not None else None
    if body.graph is not None:
        return body.graph
    if reuse and cached is not None and cached.is_file():
        return ParticleGraph.load(cached)
    from ..generator import generate_graph

    log(f"generating the particle graph of {body.name!r}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the generator's warnings are in graph.meta
        graph = generate_graph(body.world_vertices(), body.faces, body.generator)
    if cached is not None:
        graph.save(cached)
    return graph


def _pins(scene: Scene, weights: list[SkinningWeights], tracks: list[Any]) -> dict[int, Any] | None:
    """Per body: the particles nearest to its pinned vertices (their first skinning influence),
    following the body's animation when it has one."""
    from ..solver import Pin

    pins: dict[int, Any] = {}
    for k, body in enumerate(scene.bodies):
        if body.pin_vertices is not None and body.pin_vertices.size:
            idx = np.unique(weights[k].indices[body.pin_vertices, 0])
            track = tracks[k]
            pins[k] = idx if track is None else Pin(idx, lambda t, tr=track, i=idx: tr(t)[i])
    return pins or None


def _colliders(scene: Scene) -> list[Any] | None:
    """The scene's colliders moved to world space (the solver takes any object with
    ``vertices``, ``faces`` and the two friction coefficients); animated ones as
    :class:`~opd_core.solver.Collider` with their ``motion``."""
    if not scene.colliders:
        return None
    from ..solver import Collider

    start, fps = float(scene.frame_start), float(scene.solver.fps)
    out: list[Any] = []
    for c in scene.colliders:
        if c.animation is None:
            out.append(dataclasses.replace(c, vertices=c.world_vertices(), matrix_world=np.eye(4)))
            continue
        # keyframed or deforming: the triangles move with the animation, linear between frames
        motion = (lambda t, spec=c: spec.world_vertices_at(start + t * fps))
        out.append(Collider(motion(0.0), c.faces, c.static_friction, c.dynamic_friction, motion))
    return out
