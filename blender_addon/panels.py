"""Panels, modelled on Blender's own Soft Body and Cloth panels: one panel per topic, each
collapsible, short labels (the long names are in the tooltips) so that they fit the Properties
editor's default width (222 px at 1280×800).

Properties ▸ Physics ▸ **OPD Oriented Particles** (Role, and what the object has)

- Material (soft body): the preset (fills the fields below and in Collision), stiffness, density,
  damping
- Plasticity (soft body): yield, creep and the largest permanent strain
- Particles (soft body): the generator's settings, Generate, the count, the preview toggle
- Goals and Pins (soft body): the pin group, the goals (weight, group, stiffness, damping) and
  the motion the body starts with (inherited from its animation, plus velocity and spin)
- Collision (soft body or collider): friction, bounce, self collision / the collider's friction
- Solver, Cache, Quality Report (scene-wide, marked with the scene icon; shown for soft bodies,
  the only objects a bake starts from)

The 3D view's sidebar (N) has an OPD tab with the same panels under two headings, Object and
Scene. Every panel is defined once (:class:`_Topic`) and made into a class per place by
:func:`_panel_classes`. Drawing never imports numpy or the core.
"""

from __future__ import annotations

from typing import Any, Callable

import bpy

from . import jobs, stack

#: Above this many MB of .blend (convert.shape_key_cost_mb) the panel recommends the point cache.
SHAPE_KEY_WARN_MB = 100.0


# ------------------------------------------------------------------ small helpers
def _is_soft(obj: Any) -> bool:
    return obj is not None and obj.type == "MESH" and obj.opd.role == "SOFT_BODY"


def _soft_bodies(objects: Any) -> list[Any]:
    return [o for o in objects if _is_soft(o)]


def _busy(scene: Any) -> bool:
    """A job of this session runs (a ``job`` value saved by an autosave mid-job is ignored)."""
    return jobs.running["job"] is not None and scene.opd.job != "NONE"


def _megabytes(n_bytes: float) -> str:
    mb = n_bytes / 1e6
    return f"{mb:.1f} MB" if mb < 100 else f"{mb:.0f} MB"


def draw_progress(layout: Any, s: Any, details: bool = True) -> None:
    """The running job's progress bar with its phase ("Frame 7/48"), and below it the rest of
    the status ("4.4 fps · 9 s left") when ``details``. Blender 4.0+ draws its own progress
    bar, 3.x a slider of ``scene.opd.progress``."""
    head, _, rest = s.status.partition(" · ")
    col = layout.column(align=True)
    col.use_property_split = False  # the whole width for the bar, not a cut-off label beside it
    if hasattr(col, "progress"):
        col.progress(factor=s.progress / 100.0, type="BAR", text=head)
    else:
        col.prop(s, "progress", text=head, slider=True)
    if rest and details:
        col.label(text=rest)


def _prop_with_unit(layout: Any, data: Any, name: str, unit: str, text: str | None = None) -> None:
    """A property whose unit Blender cannot show, with the unit greyed under its value: beside
    the value (a label, or the field's own text) left the value too little room at the default
    width (222 px: "100 kg/…" for 1000 kg/m³). ``text`` replaces the property's name."""
    if text is None:
        layout.prop(data, name)
    else:
        layout.prop(data, name, text=text)
    split = layout.split(factor=0.4)
    split.active = False
    split.label(text="")
    split.label(text=unit)


#: Width in px of the Properties editor in Blender's default layout at 1280×800, for drawing
#: without a region (scripts, tests).
DEFAULT_REGION_WIDTH = 222
#: Average width in px of a character of the UI font at UI scale 1, a little above what ``blf``
#: measures on a report's conclusion (5.2 px in Blender 3.4, 5.4 px in 5.0, 11 pt) so that a
#: wrapped line is not cut off.
CHAR_WIDTH_PX = 6.0


def wrap_text(text: str, width_px: float, ui_scale: float = 1.0, indent_px: float = 0.0) -> list[str]:
    """``text`` in lines that fit ``width_px`` of a panel (Blender cuts a long label off with
    "…" instead of wrapping it); ``indent_px`` is taken by an icon or the panel's margins."""
    import textwrap

    chars = int((width_px - indent_px) / (CHAR_WIDTH_PX * ui_scale))
    return textwrap.wrap(text, max(chars, 12), break_on_hyphens=False) or [""]


def wrapped_label(layout: Any, context: Any, text: str, icon: str = "NONE") -> None:
    """``text`` as labels wrapped to the region's width, the first with ``icon``, the others
    indented to line up with it."""
    region = getattr(context, "region", None)
    width = region.width if region is not None and region.width > 1 else DEFAULT_REGION_WIDTH
    prefs = getattr(context, "preferences", None)
    scale = prefs.system.ui_scale if prefs is not None else 1.0
    scale = scale if scale > 0 else 1.0  # (0 without a window: the bpy module, blender -b)
    # margins of a panel (about 12 px each side), and the icon's 20 px
    indent = scale * (24 + (20 if icon != "NONE" else 0))
    col = layout.column(align=True)
    col.scale_y = 0.8  # the lines of one text closer together than separate labels
    for k, line in enumerate(wrap_text(text, width, scale, indent)):
        col.label(text=line, icon=icon if k == 0 else ("BLANK1" if icon != "NONE" else "NONE"))


def _split(layout: Any) -> None:
    layout.use_property_split = True
    layout.use_property_decorate = False


# ------------------------------------------------------------------ object topics
def draw_object(layout: Any, context: Any) -> None:
    obj = context.object
    o = obj.opd
    layout.prop(o, "role")
    if o.role == "NONE":
        layout.label(text="Pick a role to simulate", icon="INFO")
    elif o.role == "SOFT_BODY" and o.baked_frames:
        layout.label(text=f"Baked frames {o.bake_frame_start}-{o.bake_frame_start + o.baked_frames - 1}",
                     icon="CHECKMARK")
    elif o.role == "SOFT_BODY" and o.particle_count:
        layout.label(text=f"{o.particle_count} particles", icon="INFO")


def draw_material(layout: Any, context: Any) -> None:
    o = context.object.opd
    layout.prop(o, "preset")
    col = layout.column()
    col.prop(o, "stiffness")
    _prop_with_unit(col, o, "density", "kg/m³")  # Blender has no density unit
    col.prop(o, "damping")


def draw_plasticity(layout: Any, context: Any) -> None:
    """Plasticity (issue 18): yield, then how fast and how far the body keeps its deformation."""
    o = context.object.opd
    layout.prop(o, "plastic_yield", text="Yield")
    col = layout.column(align=True)
    col.active = o.plastic_yield > 0.0
    col.prop(o, "plastic_creep", text="Creep")
    col.prop(o, "plastic_max", text="Max")


def draw_particles(layout: Any, context: Any) -> None:
    obj = context.object
    o = obj.opd
    col = layout.column(align=True)
    col.prop(o, "max_radius")
    col.prop(o, "num_candidate_centers")
    col = layout.column(align=True)
    col.prop(o, "max_distance_neighbors")
    col.prop(o, "max_num_neighbors")
    s = context.scene.opd
    if _busy(context.scene) and s.job == "GENERATE":
        col = layout.column()
        draw_progress(col, s)
        col.operator("opd.cancel", icon="X")
        return
    row = layout.row(align=True)
    row.scale_y = 1.2
    row.enabled = not _busy(context.scene)
    row.operator("opd.generate", icon="MESH_UVSPHERE")
    if o.particle_count:
        row.operator("opd.clear_particles", text="", icon="X")
        from . import particles

        row = layout.row()
        system = context.scene.unit_settings.system
        mass = f"{o.particle_mass:.3g} kg" if system == "NONE" else \
            bpy.utils.units.to_string(system, "MASS", o.particle_mass, precision=3)
        row.label(text=f"{o.particle_count} particles, {mass}")
        row.prop(o, "show_preview", text="", icon="HIDE_OFF" if o.show_preview else "HIDE_ON", emboss=False)
        if not particles.looks_current(obj):
            layout.label(text="Changed since Generate", icon="INFO")  # the bake will make new ones


def draw_goals(layout: Any, context: Any) -> None:
    """Pins, then the goals as Blender's Soft Body ▸ Goal panel lays them out (weight, group,
    stiffness, damping), then the motion the body starts with."""
    obj = context.object
    o = obj.opd
    layout.prop_search(o, "pin_group", obj, "vertex_groups", text="Pins")
    col = layout.column(align=True)
    col.prop(o, "goal_default", text="Goal")
    col.prop_search(o, "goal_group", obj, "vertex_groups", text="Group")
    col = layout.column(align=True)
    col.active = o.goal_default > 0.0 or bool(o.goal_group)
    col.prop(o, "goal_stiffness", text="Stiffness")
    col.prop(o, "goal_damping", text="Damping")
    row = layout.row()
    row.use_property_split = False  # the checkbox with its whole label
    row.prop(o, "inherit_velocity")
    layout.column().prop(o, "initial_velocity", text="Velocity")
    _prop_with_unit(layout.column(), o, "initial_angular_velocity", "rad/s", text="Spin")


def draw_fracture(layout: Any, context: Any) -> None:
    """Fracture (issue 18): the break strain, and the group that says where the body breaks."""
    obj = context.object
    o = obj.opd
    layout.prop(o, "break_strain")
    row = layout.row()
    row.active = o.break_strain > 0.0
    row.prop_search(o, "break_group", obj, "vertex_groups", text="Group")


def draw_collision(layout: Any, context: Any) -> None:
    o = context.object.opd
    col = layout.column()
    col.prop(o, "friction")
    if o.role == "SOFT_BODY":
        col.prop(o, "bounce")
        row = layout.row()
        row.use_property_split = False  # a checkbox with its whole label, not a cut-off one
        row.prop(o, "self_collision")
    # a collider has friction only: the solver gives colliders no bounce (the soft body's counts
    # half) and no thickness


# ------------------------------------------------------------------ scene topics
def draw_solver(layout: Any, context: Any) -> None:
    s = context.scene.opd
    col = layout.column(align=True)
    col.prop(s, "substeps")
    col.prop(s, "iterations")
    layout.column().prop(s, "gravity")
    row = layout.row(heading="Ground", align=True)
    row.prop(s, "use_ground", text="")
    sub = row.row(align=True)
    sub.active = s.use_ground
    sub.prop(s, "ground_height", text="")
    # force fields (issue 18): the scene's Wind and Force field objects act on every body
    fields = [o for o in context.scene.objects if getattr(o, "field", None) is not None
              and o.field.type in {"WIND", "FORCE"} and not o.hide_viewport]
    if fields:
        kinds = sorted({o.field.type.title() for o in fields})
        layout.label(text=f"Force fields: {len(fields)} ({', '.join(kinds)})", icon="FORCE_WIND")


def _cache_bytes(obj: Any, frames: int) -> tuple[float, bool]:
    """(bytes the object's bake takes, whether that is measured (files) rather than estimated)."""
    import os

    from . import particle_preview

    o = obj.opd
    prev = particle_preview.preview_object(obj)
    if o.cache_file:
        total = 0.0
        for owner in [obj] + ([prev] if prev is not None else []):
            path = bpy.path.abspath(owner.opd.cache_file) if owner.opd.cache_file else ""
            total += os.path.getsize(path) if path and os.path.isfile(path) else 0.0
        return total, True
    points = len(obj.data.vertices) + (len(prev.data.vertices) if prev is not None else 3 * o.particle_count)
    return 1.6e6 * (points / 1000.0) * (frames / 100.0), False  # convert.shape_key_cost_mb


def draw_cache(layout: Any, context: Any) -> None:
    scene = context.scene
    s = scene.opd
    obj = context.object
    layout.prop(s, "output")
    col = layout.column(align=True)
    col.prop(scene, "frame_start", text="Start")
    col.prop(scene, "frame_end", text="End")
    frames = scene.frame_end - scene.frame_start + 1
    if _is_soft(obj):
        o = obj.opd
        if o.baked_frames:
            size, measured = _cache_bytes(obj, o.baked_frames)
            kind = "point cache" if o.cache_file else "shape keys"
            layout.label(text=f"{_megabytes(size)} of {kind}", icon="FILE_CACHE" if measured else "SHAPEKEY_DATA")
        elif s.output == "SHAPE_KEYS" and stack.deformers(obj):
            # shape keys would sit under the deforming modifiers: the bake says so and uses the cache
            layout.label(text="Deformed: Point Cache", icon="INFO")
        elif s.output == "SHAPE_KEYS":
            size, _ = _cache_bytes(obj, frames)
            if size / 1e6 > SHAPE_KEY_WARN_MB:
                layout.label(text=f"~{_megabytes(size)} in the .blend", icon="ERROR")
                layout.label(text="Point Cache is lighter")
    if _busy(scene):
        col = layout.column()
        if s.job == "BAKE":
            draw_progress(col, s)
            col.operator("opd.cancel", icon="X")
        else:
            col.label(text="Generating particles..." if s.job == "GENERATE" else "Quality report running...",
                      icon="TIME")
        return
    selected = _soft_bodies(context.selected_objects)
    in_scene = _soft_bodies(scene.objects)
    if selected:
        row = layout.row(align=True)
        row.scale_y = 1.3
        row.operator("opd.bake", text="Bake" if len(selected) == 1 else f"Bake ({len(selected)})", icon="PHYSICS")
        sub = row.row(align=True)
        sub.enabled = any(o.opd.baked_frames for o in selected)
        sub.operator("opd.free_bake", text="Free", icon="TRASH")
    if in_scene and (len(in_scene) > len(selected) or not selected):
        row = layout.row(align=True)
        row.operator("opd.bake", text=f"Bake All ({len(in_scene)})").all = True
        sub = row.row(align=True)
        sub.enabled = any(o.opd.baked_frames for o in in_scene)
        sub.operator("opd.free_bake", text="Free All").all = True
    if not in_scene:
        layout.label(text="No soft bodies in the scene", icon="INFO")
    elif _is_soft(obj) and obj.opd.baked_frames and obj.opd.bake_seconds:
        layout.label(text=f"Last bake took {obj.opd.bake_seconds:.1f} s", icon="TIME")


def draw_report(layout: Any, context: Any) -> None:
    """The quality report: its settings, button, last table, conclusion and plot."""
    import json

    s = context.scene.opd
    col = layout.column(align=True)
    col.prop(s, "report_tolerance")
    col.prop(s, "report_frames", text="Frames")
    # the sweep's limits, the cost cap last; short labels under a heading, like Cycles' Max
    # Bounces ("Max Substeps" is cut off at the default width)
    col = layout.column(align=True)
    col.label(text="Sweep up to")
    col.prop(s, "report_max_substeps", text="Substeps")
    col.prop(s, "report_max_iterations", text="Iterations")
    _prop_with_unit(col, s, "report_max_seconds_per_frame", "s per frame", text="Time")
    if _busy(context.scene) and s.job == "REPORT":
        col = layout.column()
        draw_progress(col, s)
        col.operator("opd.cancel", icon="X")
    else:
        row = layout.row()
        row.enabled = not _busy(context.scene)
        row.operator("opd.report", icon="GRAPH")
    if not s.report_json:
        return
    doc = json.loads(s.report_json)
    rows = doc["rows"]
    per_frame = all("seconds_per_frame" in r for r in rows)  # (a report saved before the cost cap has none)
    grid = layout.grid_flow(row_major=True, columns=3, even_columns=True, align=True)  # (a row per run)
    for head in ("setting", "s/frame" if per_frame else "time s", "error %"):
        grid.label(text=head)
    for r in rows:
        grid.label(text=r["label"] + (" *" if r["pareto"] else ""))
        grid.label(text=f"{r['seconds_per_frame' if per_frame else 'seconds']:.3g}")
        grid.label(text=f"{r['rms_worst_pct']:.3g}")
    rec = doc.get("recommendation")
    text = (doc.get("conclusion") or {}).get("text")
    if text:  # the recommendation, or what came closest within the cap
        wrapped_label(layout, context, text[:1].upper() + text[1:],
                      icon="CHECKMARK" if rec else ("ERROR" if not doc["converged"] else "INFO"))
    elif rec:
        layout.label(text=f"Best: {rec['substeps']} substeps × {rec['iterations']} it.", icon="CHECKMARK")
    elif not doc["converged"]:
        layout.label(text=f"Reference off by {doc['reference_error_pct']:.2g} %", icon="ERROR")
    if rec:
        layout.operator("opd.apply_recommendation", text=f"Apply {rec['substeps']} × {rec['iterations']}",
                        icon="CHECKMARK")
    costs = doc.get("stage_costs")
    if costs and costs.get("seconds_per_frame"):  # what each stage the scene runs costs
        col = layout.column(align=True)
        col.label(text=f"Cost per frame at {costs['setting']}")
        grid = col.grid_flow(row_major=True, columns=2, even_columns=False, align=True)
        for name, seconds in costs["seconds_per_frame"].items():
            grid.label(text=name.split("(")[0].replace("_", " "))
            grid.label(text=f"{1e3 * seconds:.3g} ms")
    img = bpy.data.images.get("OPD Quality Report")
    if img is not None:
        img.preview_ensure()
        layout.template_icon(icon_value=img.preview.icon_id, scale=12.0)


# ------------------------------------------------------------------ panel classes
class _Topic:
    """One panel's content: its label, tooltip, when it shows, how it draws."""

    def __init__(self, key: str, label: str, draw: Callable[[Any, Any], None], poll: Callable[[Any], bool],
                 description: str, scene: bool = False, closed: bool = False, split: bool = True) -> None:
        self.key, self.label, self.draw, self.poll = key, label, draw, poll
        self.description, self.scene, self.closed, self.split = description, scene, closed, split


def _poll_soft(context: Any) -> bool:
    return _is_soft(context.object)


def _poll_role(context: Any) -> bool:
    obj = context.object
    return obj is not None and obj.type == "MESH" and obj.opd.role != "NONE"


OBJECT_TOPICS = (
    _Topic("material", "Material", draw_material, _poll_soft,
           "How stiff, heavy and damped the body is"),
    _Topic("plasticity", "Plasticity", draw_plasticity, _poll_soft,
           "Strain beyond the yield becomes the body's new rest shape: dents stay", closed=True),
    _Topic("particles", "Particles", draw_particles, _poll_soft,
           "The oriented particles that fill the mesh: how many and how linked (0 = from the mesh size)"),
    _Topic("goals", "Goals and Pins", draw_goals, _poll_soft,
           "What holds the body to its animation, and the motion it starts with", closed=True),
    _Topic("fracture", "Fracture", draw_fracture, _poll_soft,
           "Where and how hard the body breaks into pieces (0 = never)", closed=True),
    _Topic("collision", "Collision", draw_collision, _poll_role,
           "Friction and bounce against the ground, colliders and other bodies", closed=True),
)
SCENE_TOPICS = (
    _Topic("solver", "Solver", draw_solver, lambda c: True,
           "Scene-wide: steps per frame, gravity and the ground, shared by every OPD body", scene=True, closed=True),
    _Topic("cache", "Cache", draw_cache, lambda c: True,
           "Scene-wide: where baked frames go, the frame range, and baking", scene=True),
    _Topic("report", "Quality Report", draw_report, lambda c: True,
           "Error against run time of substeps × iterations on the selected bodies", scene=True, closed=True),
)


def _panel_class(name: str, topic: _Topic, place: dict[str, Any], parent: str, poll: Callable[[Any], bool]) -> type:
    def draw(self: Any, context: Any) -> None:
        if topic.split:
            _split(self.layout)
        topic.draw(self.layout, context)

    def draw_header(self: Any, context: Any) -> None:
        self.layout.label(icon="SCENE_DATA")

    attrs: dict[str, Any] = {
        "bl_idname": name, "bl_label": topic.label, "bl_description": topic.description,
        "bl_parent_id": parent, "bl_options": {"DEFAULT_CLOSED"} if topic.closed else set(),
        "poll": classmethod(lambda cls, context: poll(context)), "draw": draw,
        "__doc__": topic.description, **place,
    }
    if topic.scene:
        attrs["draw_header"] = draw_header
    return type(name, (bpy.types.Panel,), attrs)


PROPERTIES = {"bl_space_type": "PROPERTIES", "bl_region_type": "WINDOW", "bl_context": "physics"}
SIDEBAR = {"bl_space_type": "VIEW_3D", "bl_region_type": "UI", "bl_category": "OPD"}


class OPD_PT_physics(bpy.types.Panel):
    """OPD in the Physics tab of the Properties editor"""

    bl_idname = "OPD_PT_physics"
    bl_label = "OPD Oriented Particles"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "physics"

    @classmethod
    def poll(cls, context: Any) -> bool:
        return context.object is not None and context.object.type == "MESH"

    def draw(self, context: Any) -> None:
        layout: Any = self.layout
        _split(layout)
        draw_object(layout, context)


class OPD_PT_sidebar_object(bpy.types.Panel):
    """The active object's OPD settings in the 3D view's sidebar"""

    bl_idname = "OPD_PT_sidebar_object"
    bl_label = "Object"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "OPD"

    def draw(self, context: Any) -> None:
        layout: Any = self.layout
        _split(layout)
        obj = context.object
        if obj is None or obj.type != "MESH":
            layout.label(text="Select a mesh object")
            return
        draw_object(layout, context)


class OPD_PT_sidebar_scene(bpy.types.Panel):
    """The scene's OPD settings in the 3D view's sidebar"""

    bl_idname = "OPD_PT_sidebar_scene"
    bl_label = "Scene"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "OPD"

    def draw_header(self, context: Any) -> None:
        layout: Any = self.layout
        layout.label(icon="SCENE_DATA")

    def draw(self, context: Any) -> None:
        layout: Any = self.layout
        soft = _soft_bodies(context.scene.objects)
        colliders = [o for o in context.scene.objects if o.type == "MESH" and o.opd.role == "COLLIDER"]
        def count(n: int, what: str) -> str:
            return f"{n} {what}{'' if n == 1 else 's'}"

        layout.label(text=f"{count(len(soft), 'soft body')}, {count(len(colliders), 'collider')}".replace(
            "bodys", "bodies"))


def _panel_classes() -> tuple[type, ...]:
    made: list[type] = [OPD_PT_physics]
    for topic in OBJECT_TOPICS + SCENE_TOPICS:
        made.append(_panel_class(f"OPD_PT_{topic.key}", topic, PROPERTIES, "OPD_PT_physics",
                                 _poll_soft if topic.scene else topic.poll))
    made += [OPD_PT_sidebar_object, OPD_PT_sidebar_scene]
    for topic in OBJECT_TOPICS:
        made.append(_panel_class(f"OPD_PT_sidebar_{topic.key}", topic, SIDEBAR, "OPD_PT_sidebar_object", topic.poll))
    for topic in SCENE_TOPICS:
        made.append(_panel_class(f"OPD_PT_sidebar_{topic.key}", topic, SIDEBAR, "OPD_PT_sidebar_scene", topic.poll))
    return tuple(made)


classes = _panel_classes()
