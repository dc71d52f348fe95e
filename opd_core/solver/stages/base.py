"""The stage protocol: what one stage of the solver offers the substep.

A stage is one part of the method with its own buffers: the soft shape matching, the plane
contacts, the rigid fit, the damping, ... :class:`~opd_core.solver.simulator.Simulator` keeps
the stages a scene needs, in the method's order, and calls their hooks in every substep:

1. ``prepare(work)`` once after the prediction (v += h g, p = x + h v): pin targets, contact
   candidates, snapshots of the substep's start;
2. ``project(work, iteration)`` in every solver iteration: the position pass (shape matching,
   push-outs, friction, fits);
3. ``velocities(work)`` once after v = (p − x)/h: the velocity pass (restitution, no speed from
   push-outs, damping).

A stage with state of its own that a resumed bake needs (the plastically flowed rest shape)
also has ``load(state)`` / ``store(state)``, called at the start and the end of every frame.

``work`` is the :class:`~opd_core.solver.workspace.Workspace`: the particle arrays in solver
order that every stage reads and writes. A stage that is not :meth:`needed` is not built, its
kernels are never called and so never compiled.
"""

from __future__ import annotations

from typing import Any

from ...jit import Launcher


class Stage:
    """Base class of the solver's stages; every hook does nothing unless overridden."""

    #: What the stage list calls it (``Simulator.stage_names()``).
    name = "stage"

    @staticmethod
    def needed(model: Any, settings: Any) -> bool:
        """Whether a scene of ``model`` needs this stage."""
        return True

    @staticmethod
    def workspace_arrays(model: Any, settings: Any) -> set[str]:
        """The optional workspace arrays the stage reads: "shape" (ellipsoid shape matrices at
        the substep's start), "shape_prev" / "shape_end" (a substep ago / at its end: the stage's
        particles turn on their own), "v_pre" (velocities before the solve)."""
        return set()

    def __init__(self, model: Any, settings: Any, work: Any) -> None:
        self.model = model
        self.settings = settings
        #: calls the stage's kernels (see :class:`~opd_core.jit.Launcher`)
        self.launch = Launcher()

    def label(self) -> str:
        """The stage's name with the options it runs with (for the stage list)."""
        return self.name

    def load(self, state: Any) -> None:
        """At the start of a frame: the stage's own part of the :class:`~..state.State`."""

    def store(self, state: Any) -> None:
        """At the end of a frame: write the stage's own part back into the state."""

    def prepare(self, work: Any) -> None:
        """Once per substep, after the prediction."""

    def project(self, work: Any, iteration: int) -> None:
        """The position pass of one solver iteration."""

    def velocities(self, work: Any) -> None:
        """The velocity pass, after v = (p − x)/h."""

    def max_penetration(self) -> float:
        """Deepest penetration the stage saw in the last substep (m)."""
        return 0.0
