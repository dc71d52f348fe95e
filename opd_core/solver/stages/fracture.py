"""Fracture: graph edges that reach their break strain break for good (:mod:`..fracture`).

Measured once per substep, at its end (after the velocity passes, so a rigid body's impact is
the whole velocity change its contacts gave it): a soft body's edges by their stretch, a rigid
body's by its impact across its crack plane. The stage only marks edges; the
:class:`~..simulator.Simulator` takes them (:meth:`Fracture.take_broken`) at the end of the
substep and rebuilds the model without them, so the pieces move apart from the next substep on.
"""

from __future__ import annotations

import numpy as np

from .. import fracture as F
from .base import Stage


class Fracture(Stage):
    """See the module docstring. ``broken`` (E,) bool marks the soft edges of :attr:`edge_i`,
    :attr:`edge_j` (solver order) that broke since :meth:`take_broken` last took them."""

    name = "fracture"

    @staticmethod
    def needed(model, settings) -> bool:
        return model.uses_fracture

    @staticmethod
    def workspace_arrays(model, settings) -> set[str]:
        breakable_rigid = model.rigid_s & (model.break_strain_s > 0.0)
        return {"v_pre"} if np.any(breakable_rigid) else set()

    def __init__(self, model, settings, work) -> None:
        super().__init__(model, settings, work)
        i, j, rest, eps = F.breakable_edges(model)
        rigid = model.rigid_s[i]
        # soft edges: measured by the kernel each substep
        self.edge_i, self.edge_j = np.ascontiguousarray(i[~rigid]), np.ascontiguousarray(j[~rigid])
        self.rest_length = np.ascontiguousarray(rest[~rigid])
        self.break_strain = np.ascontiguousarray(eps[~rigid])
        self.broken = np.zeros(self.edge_i.shape[0], dtype=np.bool_)
        # rigid edges, per body: (body, its edges as (i, j, ε_b))
        self.rigid_bodies = []
        body_of_edge = model.body_s[i[rigid]]
        for b in np.unique(body_of_edge):
            mine = body_of_edge == b
            self.rigid_bodies.append((int(b), i[rigid][mine], j[rigid][mine], eps[rigid][mine]))
        self._rigid_broken: list[np.ndarray] = []

    def label(self) -> str:
        rigid = sum(e[1].shape[0] for e in self.rigid_bodies)
        return f"{self.name}({self.edge_i.shape[0]} soft edges, {rigid} rigid edges)"

    def velocities(self, work) -> None:
        if self.edge_i.shape[0]:
            self.launch(F.edges_to_break, work.x, self.edge_i, self.edge_j, self.rest_length,
                        self.break_strain, self.broken)
        for b, ei, ej, eps in self.rigid_bodies:
            self._rigid_impact(work, b, ei, ej, eps)

    def _rigid_impact(self, work, b: int, ei, ej, eps) -> None:
        """A rigid body's impact strain ε = |ΔV| T / L on the edges across its crack plane."""
        model = self.model
        lo, hi = int(model.body_ptr_s[b]), int(model.body_ptr_s[b + 1])
        m = model.m_s[lo:hi, None]
        dv = (m * (work.v[lo:hi] - work.v_pre[lo:hi])).sum(axis=0) / model.body_mass[b]
        strain = float(np.linalg.norm(dv)) * model.body_reference_step[b] / model.body_length[b]
        if not strain >= float(eps.min()):
            return
        centre = (m * work.x[lo:hi]).sum(axis=0) / model.body_mass[b]
        crossing = F.crack_plane_crossing(work.x[lo:hi] - centre, dv, ei - lo, ej - lo)
        hit = crossing & (strain >= eps)
        if hit.any():
            self._rigid_broken.append(np.stack([ei[hit], ej[hit]], axis=1))

    def take_broken(self) -> np.ndarray:
        """The edges (P, 2) (solver order) that broke since the last call."""
        fresh = np.flatnonzero(self.broken)
        self.broken[:] = False
        pairs = [np.stack([self.edge_i[fresh], self.edge_j[fresh]], axis=1)] + self._rigid_broken
        self._rigid_broken = []
        return np.concatenate(pairs, axis=0)
