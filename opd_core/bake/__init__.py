"""Baking: a scene's frames simulated, skinned and written to disk (:func:`bake`).

- :mod:`.prepare` — graphs, skinning weights and the solver model of a scene (shared with the
  quality report);
- :mod:`.outputs` — the output files as one transaction (streams, checkpoints, publish,
  roll back);
- :mod:`.job` — :func:`bake`: prepare, open the outputs, run the frames, publish.
"""

from .job import STAT_FIELDS, BakeResult, bake
from .outputs import BAKE_JSON, PARTICLES_NPZ, WORK_DIR, load_particles
from .prepare import Prepared, prepare

__all__ = ["bake", "BakeResult", "prepare", "Prepared", "load_particles", "BAKE_JSON",
           "PARTICLES_NPZ", "WORK_DIR", "STAT_FIELDS"]
