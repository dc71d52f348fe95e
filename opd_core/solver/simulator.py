"""The step driver: one frame = substeps × iterations over the stages a scene needs.

A substep of length h (Müller & Chentanez 2011, §3, on Position Based Dynamics):

1. the shapes of the substep's start; predict v += h g, p = x + h v, q_p = exp(ω h) q
   (:class:`~.stages.Prediction`); with force fields, the exact step of gravity, the fields
   and their drag instead (:class:`~.stages.ForceFields`, the first stage);
2. every stage prepares: pin targets, contact candidates (:class:`~.pair_search.PairSearch`,
   collider planes), snapshots of the substep's start;
3. ``iterations`` times, every stage's position pass, in this order: soft shape matching,
   plane contacts (ground, colliders), pair contacts, the rigid fit, rigid bodies' contacts
   as bodies, rigid particles to their bodies' poses;
4. v = (p − x)/h, ω from the shortest arc, x = p; every stage's velocity pass: restitution of
   plane contacts, no speed from pair push-outs, the rigid bodies' sequential impulses, damping;
5. fracture: edges that reached their break strain are taken out of their objects' graphs and
   the model is rebuilt without them (:meth:`Simulator._fracture`), so the pieces are bodies of
   their own from the next substep on;
6. the stability guard (outside fastmath): NaN, Inf or |v| > max_speed stops the frame with a
   :class:`~opd_core.errors.StabilityError`; the state passed in is then left as it was.

The list of stages is :data:`STAGES`; a scene builds only those it needs
(:meth:`~.stages.base.Stage.needed`), and each kernel is compiled on its first call (and cached
on disk), so a scene without ground, contacts, friction, damping or pins neither runs nor
compiles those kernels (:meth:`Simulator.compile` reports the JIT time, :meth:`stage_names`
what runs). The loops stay in Python (as in umap): progress, cancel and checkpoints come for
free between frames.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np

from ..errors import StabilityError
from . import integrate as I
from .model import Model
from .pair_search import PairSearch
from .settings import SolverSettings
from .stages import (Damping, ForceFields, Fracture, Goals, PairContacts, Pins, PlaneContacts,
                     Plasticity, Prediction, RigidBodyContacts, RigidFit, RigidPoses,
                     SoftShapeMatching)
from .state import State
from .workspace import Workspace

#: Models smaller than this run single-threaded (see :meth:`Simulator.step`).
SERIAL_BELOW = 16384

#: The stages in the method's order; a scene builds the ones it needs.
STAGES = (
    ForceFields,        # wind and point forces with their drag: the exact step of the prediction
    Pins,               # pinned particles to their targets
    PairSearch,         # pair-contact candidates: hash grid, Verlet lists, narrow phase
    SoftShapeMatching,  # clusters and whole-body fit → XPBD goals of soft particles
    Goals,              # particles pulled towards the animation (goal springs)
    PlaneContacts,      # ground and mesh colliders: push-out, friction, restitution
    PairContacts,       # particle pairs: push-out, friction, no speed from push-outs
    RigidFit,           # rigid bodies: best rigid transform of their particles
    RigidBodyContacts,  # unpinned rigid bodies meet contacts as bodies
    RigidPoses,         # rigid particles follow their bodies
    Damping,            # PBD damping of non-rigid motion
    Plasticity,         # strain beyond the yield flows into the rest shape
    Fracture,           # edges that reached their break strain break (the model is rebuilt)
)


@dataclass
class StepStats:
    """What one frame did: for progress bars, reports and the tests.

    ``max_penetration`` is the deepest contact seen in the last substep (m),
    ``shape_residual`` the RMS distance of soft particles to their mean goal (m), energies in J
    (kinetic: translational ½ m v²; potential: −m g·x), ``guard_events`` notes such as dropped
    contacts.
    """

    max_speed: float = 0.0
    max_penetration: float = 0.0
    shape_residual: float = 0.0
    kinetic_energy: float = 0.0
    potential_energy: float = 0.0
    guard_events: list = field(default_factory=list)


class Simulator:
    """Advances a :class:`State` of a :class:`Model`; see the module docstring.

    ``stages`` is the tuple of the stage objects this model runs, in order.
    """

    def __init__(self, model: Model, settings: SolverSettings | None = None):
        self.settings = settings or model.settings
        #: per object: the (P, 2) graph-local edges that broke, in the order they broke
        self.broken_edges: dict[int, list[np.ndarray]] = {}
        #: the breaks: {"frame", "substep", "object", "edges"} each, in order
        self.breaks: list[dict] = []
        #: seconds spent in each stage since :meth:`time_stages` (None: not timed)
        self.stage_seconds: dict[str, float] | None = None
        self._build(model)

    def _build(self, model: Model) -> None:
        self.model = model
        s = self.settings
        kinds = [kind for kind in STAGES if kind.needed(model, s)]
        arrays = Prediction.workspace_arrays(model, s).union(
            *(kind.workspace_arrays(model, s) for kind in kinds))
        self.work = Workspace(model, s, arrays)
        self.h = self.work.h
        self.launch = self.work.launch
        self.prediction = Prediction(model, s, self.work)
        self.stages = tuple(kind(model, s, self.work) for kind in kinds)
        self._soft = next((st for st in self.stages if isinstance(st, SoftShapeMatching)), None)
        self._fracture_stage = next((st for st in self.stages if isinstance(st, Fracture)), None)
        if self.stage_seconds is not None:
            self._time_hooks()

    # ------------------------------------------------------------------ public
    def stage_names(self) -> list[str]:
        """The stages this model runs, in order, with their options."""
        return [stage.label() for stage in self.stages]

    def time_stages(self) -> dict[str, float]:
        """Time every stage from now on (for the quality report's cost lines): returns the dict
        that accumulates the wall seconds of each stage, by its ``name`` (a label can change as
        a body breaks), with ``prediction`` and ``velocity_update`` (v = (p − x)/h) besides.
        Timing adds two clock reads per hook; an untimed simulator runs exactly as before."""
        self.stage_seconds = {"prediction": 0.0, "velocity_update": 0.0,
                              **{stage.name: 0.0 for stage in self.stages}}
        self._time_hooks()
        return self.stage_seconds

    def _time_hooks(self) -> None:
        """Wrap the substep's hooks of this simulator's objects so each adds its wall time to
        :attr:`stage_seconds` (the prediction with the substep's start shapes; a model rebuilt
        after a break gets new objects, which :meth:`_build` wraps again)."""
        seconds = self.stage_seconds
        clock = time.perf_counter

        def timed(obj: Any, hook: str, key: str) -> None:
            run = getattr(obj, hook)

            def timed_hook(*args: Any) -> None:
                t0 = clock()
                run(*args)
                seconds[key] = seconds.get(key, 0.0) + clock() - t0

            setattr(obj, hook, timed_hook)

        timed(self.work, "begin_substep", "prediction")
        timed(self.prediction, "predict", "prediction")
        timed(self.work, "update_velocities", "velocity_update")
        for stage in self.stages:
            for hook in ("prepare", "project", "velocities"):
                timed(stage, hook, stage.name)

    def compile(self) -> float:
        """JIT (or load from the cache) the kernels of the stages this model uses; seconds."""
        t0 = time.perf_counter()
        state = State.rest(self.model)
        self.work.load(state)
        self._substep(state.time)
        if self._fracture_stage is not None:
            self._fracture_stage.take_broken()  # the rest state breaks nothing; it only compiles
        w = self.work
        I.first_unstable(w.x, w.v, w.q, self.settings.max_speed)
        I.frame_energies(w.x, w.v, self.model.m_s, *self.settings.gravity)
        return time.perf_counter() - t0

    def step(self, state: State, frame: int = 0) -> StepStats:
        """Advance ``state`` in place by one frame; raises StabilityError (state unchanged).

        Models with fewer than ``SERIAL_BELOW`` particles run their kernels on one thread: waking
        the worker threads costs more than the work, and results are the same bits either way.
        """
        if self.model.particle_count >= SERIAL_BELOW:
            return self._step(state, frame)
        threads = numba.get_num_threads()
        numba.set_num_threads(1)
        try:
            return self._step(state, frame)
        finally:
            numba.set_num_threads(threads)

    # ------------------------------------------------------------------ internals
    def _step(self, state: State, frame: int) -> StepStats:
        s = self.settings
        start = (self.model, {k: list(v) for k, v in self.broken_edges.items()}, len(self.breaks))
        self.work.load(state)
        for stage in self.stages:                  # stages' own state (the flowed rest shape)
            stage.load(state)
        try:
            for sub in range(s.substeps):
                self._substep(state.time + sub * self.h)
                work = self.work
                bad = self.launch(I.first_unstable, work.x, work.v, work.q, s.max_speed)
                if bad >= 0:
                    self._raise_unstable(bad, frame, sub)
                if self._fracture_stage is not None:
                    broken = self._fracture_stage.take_broken()
                    if broken.shape[0]:
                        self._fracture(broken, state, frame, sub)
        except StabilityError:
            if self.model is not start[0]:  # the frame is not taken, nor are its breaks
                self._build(start[0])
                self.broken_edges = start[1]
                del self.breaks[start[2]:]
            raise
        self.work.store(state)
        for stage in self.stages:
            stage.store(state)
        state.time += s.substeps * self.h
        return self._stats(frame)

    def _substep(self, t: float) -> None:
        work = self.work
        work.begin_substep(t)                      # 1. shapes at the start, then predict
        self.prediction.predict(work)
        for stage in self.stages:                  # 2. targets, candidates, snapshots
            stage.prepare(work)
        for iteration in range(self.settings.iterations):
            for stage in self.stages:              # 3. position passes
                stage.project(work, iteration)
        work.update_velocities()                   # 4. v = (p − x)/h, then velocity passes
        for stage in self.stages:
            stage.velocities(work)

    def _fracture(self, broken_s: np.ndarray, state: State, frame: int, sub: int) -> None:
        """Rebuild the model without the edges ``broken_s`` (P, 2) (solver order) at the end of
        substep ``sub``, carrying the workspace's state over (through a copy of ``state``, in
        input order, which stays as it was until the frame ends)."""
        model = self.model
        dropped = self.work.dropped_contacts
        carry = state.copy()
        self.work.store(carry)
        for stage in self.stages:  # (the flowed rest shape, in input order)
            stage.store(carry)
        ends = model.perm[broken_s]  # input order
        obj = model.object_of_particle[ends[:, 0]]
        graphs = list(model.graphs)
        from .fracture import cut_graph

        for k in np.unique(obj):
            local = np.sort(ends[obj == k] - model.object_offsets[k], axis=1)
            local = local[np.lexsort((local[:, 1], local[:, 0]))]
            graphs[k] = cut_graph(graphs[k], local)
            self.broken_edges.setdefault(int(k), []).append(local)
            self.breaks.append({"frame": int(frame), "substep": int(sub + 1), "object": int(k),
                                "edges": int(local.shape[0])})
        self._build(model.without_edges(graphs))
        self.work.load(carry)
        for stage in self.stages:
            stage.load(carry)
        self.work.dropped_contacts = dropped

    def fracture_record(self) -> dict:
        """What resuming needs of the fracture (JSON data): the broken edges per object and
        the breaks (see :meth:`restore_fracture`)."""
        return {"broken_edges": {str(k): np.concatenate(v).tolist()
                                 for k, v in sorted(self.broken_edges.items())},
                "breaks": [dict(b) for b in self.breaks]}

    def restore_fracture(self, record: dict) -> None:
        """Take the broken edges of :meth:`fracture_record` out of this model's graphs (a
        resumed bake then simulates the pieces the uninterrupted one had at that frame)."""
        from .fracture import cut_graph

        edges = {int(k): np.asarray(v, dtype=np.int64).reshape(-1, 2)
                 for k, v in (record or {}).get("broken_edges", {}).items()}
        if not edges:
            return
        graphs = list(self.model.graphs)
        for k, pairs in sorted(edges.items()):
            graphs[k] = cut_graph(graphs[k], pairs)
            self.broken_edges[k] = [pairs]
        self.breaks = [dict(b) for b in record.get("breaks", [])]
        self._build(self.model.without_edges(graphs))

    def _stats(self, frame: int) -> StepStats:
        work, s = self.work, self.settings
        stats = StepStats()
        if work.dropped_contacts:
            stats.guard_events.append(
                f"frame {frame}: {work.dropped_contacts} particle contacts were dropped (more "
                f"than contact_capacity = {s.contact_capacity} per particle); raise "
                f"contact_capacity")
        vmax2, kinetic, potential = self.launch(I.frame_energies, work.x, work.v, self.model.m_s,
                                                *s.gravity)
        stats.max_speed = math.sqrt(vmax2)
        stats.kinetic_energy = kinetic
        stats.potential_energy = potential
        stats.max_penetration = max((stage.max_penetration() for stage in self.stages),
                                    default=0.0)
        if self._soft is not None:
            stats.shape_residual = self._soft.shape_residual()
        return stats

    def _raise_unstable(self, s_idx: int, frame: int, sub: int) -> None:
        k, body, local = self.model.describe_particle(s_idx)
        w = self.work
        v = w.v[s_idx]
        finite = bool(np.all(np.isfinite(w.x[s_idx])) and np.all(np.isfinite(v))
                      and np.all(np.isfinite(w.q[s_idx])))
        what = ("became NaN/Inf" if not finite else
                f"reached |v| = {float(np.linalg.norm(v)):.4g} m/s > max_speed = {self.settings.max_speed:g}")
        raise StabilityError(
            f"stability guard: frame {frame}, substep {sub + 1}/{self.settings.substeps}: particle "
            f"{local} of object {k} (body {body}) {what}; the simulation is unstable. Increase "
            f"substeps (now {self.settings.substeps}), lower the stiffness or the initial velocities; "
            f"frames before {frame} are valid",
            frame=frame, body=body, particle=local,
        )
