"""What each stage of the solver costs per frame at one setting: the report's cost lines.

A scene pays only for the stages it uses (:meth:`~opd_core.solver.Simulator.stage_names`); this
says how much each costs, so that an artist sees what plasticity, fracture, a force field or
self-collision adds to a bake. One in-process run of the scene at the setting, each stage's hooks
timed (:meth:`~opd_core.solver.Simulator.time_stages`) after a warm-up that loads every kernel;
the numbers are wall seconds on this machine and as noisy as it is.
"""

from __future__ import annotations

import time
from typing import Any

from ..errors import StabilityError
from .grid import SolverSetting

#: Frames the cost run simulates at most (the costs are means per frame).
COST_FRAMES = 24


def measure_stage_costs(scene: Any, setting: SolverSetting, frames: int = COST_FRAMES) -> dict[str, Any]:
    """Seconds per frame of every stage of ``scene`` (its graphs attached, as the report's
    :class:`~.runner.PreparedScene` has them) at ``setting``.

    Returns ``{"setting": label, "frames": n, "seconds_per_frame": {stage: s},
    "total_seconds_per_frame": s}`` with the stages in the method's order (``prediction`` first,
    ``velocity_update`` after the position passes); a run the stability guard stops counts the
    frames it did.
    """
    from ..bake import prepare
    from ..solver import Simulator

    prepared = prepare(scene.with_overrides(substeps=setting.substeps, iterations=setting.iterations))
    sim = Simulator(prepared.model, prepared.scene.solver)
    sim.compile()
    state = prepared.rest_state()
    seconds = sim.time_stages()
    total = max(1, min(int(frames), prepared.scene.frame_count - 1))
    done = 0
    t0 = time.perf_counter()
    try:
        for frame in range(1, total + 1):
            sim.step(state, frame)
            done += 1
    except StabilityError:
        pass
    wall = time.perf_counter() - t0
    per = max(done, 1)
    # by the stages' labels at the end (a rebuilt model after a break keeps its stages' names)
    labels = {stage.name: stage.label() for stage in sim.stages}
    order = ["prediction", *(k for k in seconds if k not in ("prediction", "velocity_update")),
             "velocity_update"]
    return {
        "setting": setting.label,
        "frames": done,
        "seconds_per_frame": {labels.get(name, name): seconds[name] / per for name in order},
        "total_seconds_per_frame": wall / per,
    }


def cost_line(costs: dict[str, Any]) -> str:
    """One line for the terminal and the log: each stage's milliseconds per frame."""
    parts = [f"{name} {1e3 * s:.3g}" for name, s in costs["seconds_per_frame"].items()]
    return (f"cost per frame at {costs['setting']} ({costs['frames']} frames, ms): "
            + ", ".join(parts) + f"; solver total {1e3 * costs['total_seconds_per_frame']:.3g}")
