"""Defaults of the settings that the Blender add-on shows as properties: one number, one place.

The settings dataclasses (:class:`~opd_core.solver.Material`, :class:`~opd_core.solver.Ground`,
:class:`~opd_core.solver.SolverSettings`, :class:`~opd_core.generator.GeneratorSettings`,
:class:`~opd_core.report.ReportSettings`) take these defaults from here, and so do the add-on's
``obj.opd`` and ``scene.opd`` properties.

This module imports nothing, not even numpy: Blender defines an add-on's properties when the add-on
is enabled, before the add-on has unpacked its bundled numpy and numba (Debian's Blender 3.4 has no
numpy), and importing numba there would make enabling slow. Settings the add-on does not show keep
their defaults in their dataclass.
"""

from __future__ import annotations

# Material (opd_core.solver.settings): the add-on's one "Friction" sets both coefficients
STIFFNESS = 0.5
DAMPING = 0.05
BOUNCE = 0.0
STATIC_FRICTION = 0.5
SELF_COLLISION = True
# Plasticity and fracture (Material): off unless a body sets plastic_yield or break_strain
PLASTIC_YIELD = 0.0
PLASTIC_CREEP = 0.5
PLASTIC_MAX = 0.5
BREAK_STRAIN = 0.0

# Goals (opd_core.scene.BodySpec): pulled towards the body's animation
GOAL_DEFAULT = 0.0
GOAL_STIFFNESS = 0.5
GOAL_DAMPING = 0.0
INHERIT_VELOCITY = True

# Force fields (opd_core.solver.force_fields.ForceField, TOML [[force]]): Blender's Wind and
# Force fields. Strength in m/s² (Blender's default 1); a wind's drag (1/s) makes its terminal
# speed strength / drag; a point force has none unless given (Blender's Flow, default 0)
FORCE_STRENGTH = 1.0
WIND_DRAG = 1.0
POINT_DRAG = 0.0
FORCE_FALLOFF = "sphere"
FORCE_FALLOFF_POWER = 0.0
FORCE_NOISE = 0.0
FORCE_NOISE_SCALE = 1.0
FORCE_NOISE_FREQUENCY = 1.0

# Ground (opd_core.solver.settings)
GROUND_HEIGHT = 0.0

# SolverSettings (opd_core.solver.settings)
SUBSTEPS = 12
ITERATIONS = 1
GRAVITY = (0.0, 0.0, -9.81)

# GeneratorSettings (opd_core.generator.settings); its other fields default to None = "derive
# from the mesh size", which the add-on shows as 0
DENSITY = 1000.0

# ReportSettings (opd_core.report.run); frames None = the scene's frame range (0 in the add-on)
REPORT_TOLERANCE_PCT = 1.0
REPORT_MAX_SUBSTEPS = 16
REPORT_MAX_ITERATIONS = 4
# The quality report's cost cap, seconds of solver + skinning per frame: when no swept setting
# is within the tolerance the sweep goes on until one is or the next would take longer, and no
# setting above it is recommended. 1 s per frame bakes 10 s of animation at 24 fps in 4 minutes,
# the longest we expect a user to wait for a bake; and the report's own longest run (24 frames,
# 3 repeats) then takes about 75 s. (Measured on the five example scenes, 2 shared cores: see
# docs/accuracy.md.)
REPORT_MAX_SECONDS_PER_FRAME = 1.0
