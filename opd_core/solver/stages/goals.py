"""Goals: particles pulled towards where the animation puts them (:mod:`..goal_springs`).

Each substep the targets of every goal object are read at the substep's end (``target(t)``
of its :class:`~..model.Goal`, which interpolates the animation's frames); each iteration
pulls the goal particles towards them, after the shape matching and before the contacts
(which win: a body following an animation still does not pass through the ground); the
velocity pass damps the soft particles' velocity relative to the targets'. Rigid bodies'
particles are pulled too, and their body follows through the rigid fit.
"""

from __future__ import annotations

import numpy as np

from .. import goal_springs as GS
from ..settings import compliance_ratio, damping_per_substep, goal_reference_step
from .base import Stage


class Goals(Stage):
    name = "goals"

    @staticmethod
    def needed(model, settings) -> bool:
        return model.uses_goals

    def __init__(self, model, settings, work) -> None:
        super().__init__(model, settings, work)
        n, h = model.particle_count, work.h
        # the goal springs' own reference step (settings.GOAL_REFERENCE_STEP), ∝ √size
        steps = np.array([goal_reference_step(model.body_length[b]) for b in model.body_s])
        stiffness, damping = model.goal_stiffness_s, model.goal_damping_s
        pulled = (stiffness > 0.0) & (model.inv_m_s > 0.0)
        self.idx = np.flatnonzero(pulled).astype(np.int64)
        self.beta = np.array([compliance_ratio(s, h, t) if pull else 0.0
                              for s, t, pull in zip(stiffness, steps, pulled)])
        self.damp = np.array([damping_per_substep(d, h, t) if d > 0.0 else 0.0
                              for d, t in zip(damping, steps)])
        # soft particles only: a rigid body's velocity is its fit's
        self.damp_idx = np.flatnonzero((self.damp > 0.0) & (model.inv_m_s > 0.0)
                                       & ~model.rigid_s).astype(np.int64)
        self.target = np.zeros((n, 3))
        self.target_start = np.zeros((n, 3))
        self.lam = np.zeros((n, 3))
        self._time = None  # the time ``target`` holds

    def label(self) -> str:
        return f"{self.name}({self.idx.size} pulled, {self.damp_idx.size} damped)"

    def _read(self, t: float, out: np.ndarray) -> None:
        for k, s_idx, goal in self.model.goal_groups:
            out[s_idx] = np.asarray(goal.target(t), dtype=np.float64).reshape(-1, 3)

    def prepare(self, work) -> None:
        t0, t1 = work.time, work.time + work.h
        if self._time is not None and self._time == t0:
            self.target_start[:] = self.target
        else:
            self._read(t0, self.target_start)
        self._read(t1, self.target)
        self._time = t1
        self.lam[:] = 0.0

    def project(self, work, iteration: int) -> None:
        self.launch(GS.goal_project, work.p, self.target, self.beta, self.lam, self.idx)

    def velocities(self, work) -> None:
        if self.damp_idx.size:
            self.launch(GS.goal_damp, work.v, self.target, self.target_start, work.inv_h,
                        self.damp, self.damp_idx)
