"""Mesh → graph of oriented particles (ellipsoids), ready for the solver.

Example::

    from opd_core.generator import GeneratorSettings, generate_graph
    graph = generate_graph(vertices, faces, GeneratorSettings(num_candidate_centers=1500))

Modules, one concept each: :mod:`.settings` (parameters and their mesh-relative defaults),
:mod:`.winding` (inside test), :mod:`.inside` (its per-cell cache), :mod:`.sampling`
(interior samples and Lloyd relaxation),
:mod:`.sheets` (open surfaces), :mod:`.ellipsoids` (moment fitting), :mod:`.edges`
(segment-inside edges with a degree cap), :mod:`.bodies` (components and warnings),
:mod:`.coverage` (quality numbers), :mod:`.coarse` (one particle for a whole solid, when the
request is coarser than the body), :mod:`.pipeline` (the steps in order).
"""

from __future__ import annotations

from .pipeline import GeneratorWarning, generate_graph
from .settings import GeneratorSettings

__all__ = ["GeneratorSettings", "GeneratorWarning", "generate_graph"]
