"""Pins that follow a target: pinned particles (inverse mass 0) moved to where ``target(t)``
puts them at the substep's end. Pins without a target stay where they are (the prediction
leaves particles of inverse mass 0 at x), so a scene with only those does not need this stage.
"""

from __future__ import annotations

import numpy as np

from .base import Stage


class Pins(Stage):
    name = "pins"

    @staticmethod
    def needed(model, settings) -> bool:
        return any(target is not None for _k, _idx, target in model.pin_groups)

    def prepare(self, work) -> None:
        t = work.time + work.h
        for _k, idx, target in self.model.pin_groups:
            if target is not None:
                work.p[idx] = np.asarray(target(t), dtype=np.float64).reshape(-1, 3)
