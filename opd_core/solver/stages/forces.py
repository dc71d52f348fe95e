"""Force fields: wind and point forces with their drag, in the prediction (:mod:`..forces`).

The first ``prepare`` of a substep: after the prediction (v += h g, p = x + h v) every unpinned
particle takes the exact step of gravity, the fields and their drag over the substep instead,
so a body in a steady wind reaches the terminal velocity (s d + g)/k at any substeps. The fields
are static (read once from the scene) and the noise is a function of position and time, so the
stage keeps no state between substeps and a resumed bake needs nothing from it.
"""

from __future__ import annotations

from .. import forces as F
from ..force_fields import pack_force_fields
from .base import Stage


class ForceFields(Stage):
    name = "forces"

    @staticmethod
    def needed(model, settings) -> bool:
        return model.uses_forces

    def __init__(self, model, settings, work) -> None:
        super().__init__(model, settings, work)
        self.fields, self.waves = pack_force_fields(model.forces)

    def label(self) -> str:
        kinds = [f.kind for f in self.model.forces]
        return f"{self.name}({kinds.count('wind')} wind, {kinds.count('point')} point)"

    def prepare(self, work) -> None:
        gx, gy, gz = self.settings.gravity
        self.launch(F.apply_force_fields, work.x, work.v, work.p, self.model.inv_m_s, self.fields,
                    self.waves, gx, gy, gz, work.h, work.time)
