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
        Per body: the (4, 4) inverse of its ``matrix_world`` (PC2 frames are object-local).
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
    warnings: list[str] = field(default_factory=list)
    generate_s: float = 0.0
    weights_s: float = 0.0

    @property
    def graphs(self) -> list[ParticleGraph]:
        return [body.graph for body in self.scene.bodies]

    def rest_state(self):
        """The initial :class:`~opd_core.solver.State`: rest pose, the bodies' velocities."""
        from ..solver import State

        bodies = self.scene.bodies
        return State.rest(
            self.model,
            velocity=np.array([b.velocity for b in bodies], dtype=np.float64),
            angular_velocity=np.array([b.angular_velocity for b in bodies], dtype=np.float64),
        )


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
    weights_s = time.perf_counter() - t0
    return Prepared(scene, weights, to_local, build_model(scene, weights), found, generate_s,
                    weights_s)


def build_model(scene: Scene, weights: list[SkinningWeights]):
    """The solver :class:`~opd_core.solver.Model` of a scene whose bodies carry their graphs."""
    from ..solver import Model

    return Model.build([b.graph for b in scene.bodies], [b.material for b in scene.bodies],
                       scene.solver, ground=scene.ground, pins=_pins(scene, weights),
                       colliders=_colliders(scene))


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


def _pins(scene: Scene, weights: list[SkinningWeights]) -> dict[int, np.ndarray] | None:
    """Per body: the particles nearest to its pinned vertices (their first skinning influence)."""
    pins = {}
    for k, body in enumerate(scene.bodies):
        if body.pin_vertices is not None and body.pin_vertices.size:
            pins[k] = np.unique(weights[k].indices[body.pin_vertices, 0])
    return pins or None


def _colliders(scene: Scene) -> list[Any] | None:
    """The scene's colliders moved to world space (the solver takes any object with
    ``vertices``, ``faces`` and the two friction coefficients)."""
    if not scene.colliders:
        return None
    return [dataclasses.replace(c, vertices=c.world_vertices(), matrix_world=np.eye(4))
            for c in scene.colliders]
