"""OPD's settings stored in the .blend: ``obj.opd`` per object and ``scene.opd`` per scene.

Material and generator settings carry the names of the scene file (``examples/*.toml``), so a
script can copy one into the other. Generator values of 0 mean "derive from the mesh size", like
an unset key in the scene file.

Defaults are the core's (:mod:`opd_core.defaults`, which its settings dataclasses read too), so a
new object bakes like a scene file that leaves the keys unset. That module needs no numpy:
properties are defined when the add-on is enabled, before numpy may be importable.
"""

from __future__ import annotations

from typing import Any

import bpy
from bpy.props import (
    BoolProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from . import env

#: The core's defaults (numpy-free).
D = env.light_core_module("defaults")
#: The core's material presets (numpy-free): one table for scene files and the add-on.
P = env.light_core_module("presets")

ROLE_ITEMS = [
    ("NONE", "None", "Not simulated by OPD"),
    ("SOFT_BODY", "Soft Body", "Simulated with oriented particles; baked to shape keys or a point cache"),
    ("COLLIDER", "Collider", "Static obstacle that soft bodies collide with"),
]

OUTPUT_ITEMS = [
    ("SHAPE_KEYS", "Shape Keys", "One shape key per baked frame, stored in the .blend"),
    ("POINT_CACHE", "Point Cache", "A PC2 file in //opd_cache/ next to the .blend, played by a Mesh Cache modifier"),
]


def _get_show_preview(self: Any) -> bool:
    from . import particle_preview

    return particle_preview.is_shown(self.id_data, bpy.context.view_layer)


def _set_show_preview(self: Any, value: bool) -> None:
    """Show or hide the preview; showing particles that have no preview (yet) makes one."""
    from . import particle_preview

    obj = self.id_data
    if particle_preview.set_shown(obj, bpy.context.view_layer, value) or not value:
        return
    from . import particles

    env.core()
    graph = particles.any_stored_graph(obj)
    if graph is not None:
        particle_preview.write_preview(bpy.context, obj, graph)


# ------------------------------------------------------------------ material presets (issue 18)
#: Custom, then the core's presets in its order; the numbers are what ``preset_index`` stores.
PRESET_ITEMS = [("CUSTOM", "Custom", "The material fields as you set them", 0)] + [
    (name.upper(), p["label"], p["description"], k + 1) for k, (name, p) in enumerate(P.PRESETS.items())
]


def _preset_matches(o: Any, name: str) -> bool:
    """Whether every field preset ``name`` sets (that ``obj.opd`` has) still holds its value.
    Blender stores float properties as float32: equal to 1e-6."""
    import math

    return all(math.isclose(float(getattr(o, key)), value, rel_tol=1e-6, abs_tol=1e-7)
               for key, value in P.preset_values(name).items() if hasattr(o, key))


def _get_preset(self: Any) -> int:
    """The chosen preset while its values hold; Custom as soon as a field it set is edited (the
    edit is kept), so the selector never names a material the fields no longer are."""
    index = int(self.preset_index)
    if 0 < index <= len(P.NAMES) and _preset_matches(self, P.NAMES[index - 1]):
        return index
    return 0


def _set_preset(self: Any, value: int) -> None:
    """Choosing a preset fills the fields it sets (those ``obj.opd`` has: the plasticity and
    fracture fields only where the add-on shows them); they stay editable. Custom changes none."""
    self.preset_index = value
    if 0 < value <= len(P.NAMES):
        for key, v in P.preset_values(P.NAMES[value - 1]).items():
            if hasattr(self, key):
                setattr(self, key, v)


class OPD_PG_object(bpy.types.PropertyGroup):
    """Per-object OPD settings (``obj.opd``)."""

    role: EnumProperty(  # type: ignore[valid-type]
        name="Role", description="What OPD does with this object", items=ROLE_ITEMS, default="NONE"
    )
    # material ----------------------------------------------------------------------------
    preset: EnumProperty(  # type: ignore[valid-type]
        name="Preset",
        description="Fill the material from a preset (stiffness, density, friction, damping, bounce, "
                    "plasticity, fracture); the fields stay editable, and editing one shows Custom. "
                    "Every preset looks alike at any object size",
        items=PRESET_ITEMS, get=_get_preset, set=_set_preset,
    )
    preset_index: IntProperty(  # type: ignore[valid-type]
        name="Preset Chosen", description="The preset last chosen (0 = Custom)", default=0, min=0,
        options={"HIDDEN"},
    )
    stiffness: FloatProperty(  # type: ignore[valid-type]
        name="Stiffness",
        description="Shape stiffness: 0 is jelly, 1 is rigid; independent of substeps and iterations",
        default=D.STIFFNESS, min=0.0, max=1.0, subtype="FACTOR",
    )
    density: FloatProperty(  # type: ignore[valid-type]
        name="Density", description="Mass per volume in kg/m³ (water 1000, rubber 1100, wood 600); a change "
                                    "needs new particles (their masses)",
        default=D.DENSITY, min=1e-3, soft_max=20000.0, precision=0,
    )
    friction: FloatProperty(  # type: ignore[valid-type]
        name="Friction", description="Coulomb friction coefficient against the ground, colliders and other bodies",
        default=D.STATIC_FRICTION, min=0.0, soft_max=2.0,
    )
    damping: FloatProperty(  # type: ignore[valid-type]
        name="Damping",
        description="Removes the non-rigid part of the velocity each step: 0 keeps every wobble, 1 removes it",
        default=D.DAMPING, min=0.0, max=0.99, subtype="FACTOR",
    )
    bounce: FloatProperty(  # type: ignore[valid-type]
        name="Bounce", description="How much of the impact speed survives a collision (restitution-like)",
        default=D.BOUNCE, min=0.0, max=1.0, subtype="FACTOR",
    )
    self_collision: BoolProperty(  # type: ignore[valid-type]
        name="Self Collision", description="Particles of this object collide with each other",
        default=D.SELF_COLLISION,
    )
    # plasticity (issue 18): strain beyond the yield becomes the body's new rest shape
    plastic_yield: FloatProperty(  # type: ignore[valid-type]
        name="Plastic Yield",
        description="Strain at which the body starts to keep its deformation (0.05 = 5 %); 0 is elastic "
                    "and costs nothing",
        default=D.PLASTIC_YIELD, min=0.0, soft_max=0.5, precision=3,
    )
    plastic_creep: FloatProperty(  # type: ignore[valid-type]
        name="Plastic Creep",
        description="How fast strain beyond the yield becomes permanent: 1 at once, small values slowly "
                    "(the same at any substeps)",
        default=D.PLASTIC_CREEP, min=0.0, max=1.0, subtype="FACTOR",
    )
    plastic_max: FloatProperty(  # type: ignore[valid-type]
        name="Plastic Max",
        description="The largest permanent strain (at least the yield): the body keeps no more deformation "
                    "than this",
        default=D.PLASTIC_MAX, min=0.0, soft_max=2.0, precision=3,
    )
    pin_group: StringProperty(  # type: ignore[valid-type]
        name="Pins",
        description="Vertex group whose vertices (weight > 0.5) stay where they are; empty pins nothing",
        default="",
    )
    # goals and inherited motion (issue 17); defaults are BodySpec's (the defaults check says so)
    goal_default: FloatProperty(  # type: ignore[valid-type]
        name="Goal",
        description="How strongly vertices outside the goal group are pulled towards where the animation "
                    "(keyframes, parents, armature, shape keys, modifiers) puts them: 0 is free, 1 follows it",
        default=D.GOAL_DEFAULT, min=0.0, max=1.0, subtype="FACTOR",
    )
    goal_group: StringProperty(  # type: ignore[valid-type]
        name="Goal Group",
        description="Vertex group whose weights (0..1) set the goal per vertex; vertices outside it use Goal. "
                    "Empty: every vertex uses Goal",
        default="",
    )
    goal_stiffness: FloatProperty(  # type: ignore[valid-type]
        name="Goal Stiffness",
        description="How hard the goals pull, like Stiffness: the same look at any substeps, iterations and "
                    "object size; weight 1 with goal stiffness 1 follows the animation exactly",
        default=D.GOAL_STIFFNESS, min=0.0, max=1.0, subtype="FACTOR",
    )
    # fracture (issue 18): the material's break strain, and where the body may break
    break_strain: FloatProperty(  # type: ignore[valid-type]
        name="Break Strain",
        description="Stretch of a particle link (0.05 = 5 %) at which it breaks for good and the body "
                    "splits into pieces; a rigid body breaks on impacts this hard. 0 never breaks",
        default=D.BREAK_STRAIN, min=0.0, soft_max=1.0, precision=3,
    )
    break_group: StringProperty(  # type: ignore[valid-type]
        name="Break Group",
        description="Vertex group whose weights (0..1) say how breakable each region is: the break strain "
                    "is Break Strain / weight, so 0.5 is twice as tough and 0 (or outside the group) never "
                    "breaks. Empty: the whole body breaks at Break Strain",
        default="",
    )
    goal_damping: FloatProperty(  # type: ignore[valid-type]
        name="Goal Damping", description="Damps the swinging about the goals: 0 keeps it, 1 removes it",
        default=D.GOAL_DAMPING, min=0.0, max=1.0, subtype="FACTOR",
    )
    inherit_velocity: BoolProperty(  # type: ignore[valid-type]
        name="Inherit Velocity",
        description="Start with the velocity and spin the object's animation has at the start frame "
                    "(from the frame before it to the start frame)",
        default=D.INHERIT_VELOCITY,
    )
    initial_velocity: FloatVectorProperty(  # type: ignore[valid-type]
        name="Initial Velocity", description="Velocity added at the start frame (world space)",
        default=(0.0, 0.0, 0.0), size=3, subtype="VELOCITY", unit="VELOCITY",
    )
    initial_angular_velocity: FloatVectorProperty(  # type: ignore[valid-type]
        name="Initial Spin",
        description="Angular velocity added at the start frame, in radians per second about the world axes",
        default=(0.0, 0.0, 0.0), size=3, subtype="XYZ",
    )
    # generator ---------------------------------------------------------------------------
    max_radius: FloatProperty(  # type: ignore[valid-type]
        name="Radius", description="Largest ellipsoid semi-axis (Max Radius); alone it also sets the particle "
                                   "count. 0 derives it from the mesh size",
        default=0.0, min=0.0, soft_max=10.0, unit="LENGTH", precision=4,
    )
    num_candidate_centers: IntProperty(  # type: ignore[valid-type]
        name="Count", description="About how many particles to make (Candidate Centers); 0 derives it (1500, or "
                                  "from Radius when that is set)",
        default=0, min=0, soft_max=20000,
    )
    max_distance_neighbors: FloatProperty(  # type: ignore[valid-type]
        name="Reach", description="Longest link between two particle centres (Neighbour Distance); 0 derives it "
                                  "(about 2.4 particle spacings)",
        default=0.0, min=0.0, soft_max=5.0, unit="LENGTH", precision=4,
    )
    max_num_neighbors: IntProperty(  # type: ignore[valid-type]
        name="Links", description="Most neighbours a particle is linked to (Max Neighbours); 0 derives it (9)",
        default=0, min=0, soft_max=32,
    )
    show_preview: BoolProperty(  # type: ignore[valid-type]
        name="Show Particles",
        description="Show the particles as orange ellipsoids in front of the mesh (they follow the bake); "
                    "the preview object's eye in the Outliner",
        get=_get_show_preview, set=_set_show_preview,
    )
    # what OPD made (read-only bookkeeping, used by free bake and re-bake) -----------------
    particle_count: IntProperty(name="Particles", default=0, options={"HIDDEN"})  # type: ignore[valid-type]
    particle_bodies: IntProperty(name="Particle Bodies", default=0, options={"HIDDEN"})  # type: ignore[valid-type]
    particle_mass: FloatProperty(  # type: ignore[valid-type]
        name="Mass", description="Total mass of the particles", default=0.0, unit="MASS", options={"HIDDEN"})
    generate_seconds: FloatProperty(  # type: ignore[valid-type]
        name="Generate Time", description="Seconds the last generation took", default=0.0, options={"HIDDEN"})
    bake_frame_start: IntProperty(name="Baked From", default=0, options={"HIDDEN"})  # type: ignore[valid-type]
    bake_seconds: FloatProperty(name="Bake Time", default=0.0, options={"HIDDEN"})  # type: ignore[valid-type]
    created_basis: BoolProperty(  # type: ignore[valid-type]
        name="OPD Made Basis", description="OPD added the Basis shape key (removed again by Free Bake)",
        default=False, options={"HIDDEN"},
    )
    created_action: StringProperty(name="OPD Made Action", default="", options={"HIDDEN"})  # type: ignore[valid-type]
    baked_frames: IntProperty(name="Baked Frames", default=0, options={"HIDDEN"})  # type: ignore[valid-type]
    cache_file: StringProperty(name="Cache File", default="", options={"HIDDEN"})  # type: ignore[valid-type]
    last_report: StringProperty(name="Last Report", default="", options={"HIDDEN"})  # type: ignore[valid-type]


class OPD_PG_scene(bpy.types.PropertyGroup):
    """Per-scene OPD settings (``scene.opd``); the frame range is the scene's own."""

    substeps: IntProperty(  # type: ignore[valid-type]
        name="Substeps", description="Solver steps per frame; more is stiffer and more stable (prefer over iterations)",
        default=D.SUBSTEPS, min=1, soft_max=256,
    )
    iterations: IntProperty(  # type: ignore[valid-type]
        name="Iterations", description="Constraint iterations per substep", default=D.ITERATIONS, min=1,
        soft_max=32,
    )
    gravity: FloatVectorProperty(  # type: ignore[valid-type]
        name="Gravity", description="Gravity acceleration (z up)", default=D.GRAVITY,
        size=3, subtype="ACCELERATION", unit="ACCELERATION",
    )
    use_ground: BoolProperty(  # type: ignore[valid-type]
        name="Ground", description="Collide with an infinite horizontal ground plane", default=True
    )
    ground_height: FloatProperty(  # type: ignore[valid-type]
        name="Ground Height", description="Height (world z) of the ground plane", default=D.GROUND_HEIGHT,
        unit="LENGTH",
    )
    output: EnumProperty(  # type: ignore[valid-type]
        name="Output", description="Where baked frames go", items=OUTPUT_ITEMS, default="SHAPE_KEYS"
    )
    # quality report (opd.report): what it sweeps, and its last result
    report_tolerance: FloatProperty(  # type: ignore[valid-type]
        name="Tolerance", description="Acceptable RMS vertex error, as a fraction of the bounding-box diagonal",
        default=D.REPORT_TOLERANCE_PCT / 100.0, min=1e-6, max=1.0, soft_max=0.1, precision=3,
    )
    report_max_substeps: IntProperty(  # type: ignore[valid-type]
        name="Max Substeps", description="Largest substep count the quality report tests (powers of two from 1)",
        default=D.REPORT_MAX_SUBSTEPS, min=1, soft_max=128,
    )
    report_max_iterations: IntProperty(  # type: ignore[valid-type]
        name="Max Iterations", description="Largest iteration count the quality report tests (powers of two from 1)",
        default=D.REPORT_MAX_ITERATIONS, min=1, soft_max=32,
    )
    report_max_seconds_per_frame: FloatProperty(  # type: ignore[valid-type]
        name="Max Time",
        description="Cost cap, in seconds of bake time per frame: when no tested setting is within the "
                    "tolerance the report goes on (more substeps, then iterations) until one is or the next "
                    "would take longer than this; no setting above it is recommended",
        default=D.REPORT_MAX_SECONDS_PER_FRAME, min=1e-3, soft_max=10.0, precision=2, step=10,
    )
    report_frames: IntProperty(  # type: ignore[valid-type]
        name="Report Frames", description="Frames the quality report simulates (0 = the scene's frame range)",
        default=0, min=0,
    )
    report_json: StringProperty(  # type: ignore[valid-type]
        name="Quality Report", description="The last quality report's table (JSON)", default="", options={"HIDDEN"},
    )
    # what panels show of the running job (opd.generate / opd.bake): display only, the job
    # itself lives in jobs.running; a value saved mid-job (autosave) is ignored by the panels
    job: EnumProperty(  # type: ignore[valid-type]
        name="Job", items=[("NONE", "None", ""), ("GENERATE", "Generate", ""), ("BAKE", "Bake", ""),
                           ("REPORT", "Quality Report", "")],
        default="NONE", options={"HIDDEN"},
    )
    progress: FloatProperty(  # type: ignore[valid-type]
        name="Progress", description="Share of the job done (of the frames, for a bake)", default=0.0, min=0.0,
        max=100.0, subtype="PERCENTAGE", precision=0, options={"HIDDEN"},
    )
    status: StringProperty(name="Status", default="", options={"HIDDEN"})  # type: ignore[valid-type]


classes = (OPD_PG_object, OPD_PG_scene)


def register_properties() -> None:
    bpy.types.Object.opd = PointerProperty(type=OPD_PG_object)  # type: ignore[attr-defined]
    bpy.types.Scene.opd = PointerProperty(type=OPD_PG_scene)  # type: ignore[attr-defined]


def unregister_properties() -> None:
    del bpy.types.Object.opd  # type: ignore[attr-defined]
    del bpy.types.Scene.opd  # type: ignore[attr-defined]
