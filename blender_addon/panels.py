"""Panels: the Physics tab of the Properties editor and an "OPD" tab in the 3D view's sidebar.

Both draw the same content (object role, material, generator, pins; scene settings; buttons).
Drawing never imports numpy or the core.
"""

from __future__ import annotations

from typing import Any

import bpy

#: Above this many frames × vertices (MB of .blend by the measured 1.6 MB per 1k vertices per 100
#: frames) the panel recommends the point cache.
SHAPE_KEY_WARN_MB = 100.0


def _draw_object(layout: Any, obj: Any) -> None:
    o = obj.opd
    layout.prop(o, "role")
    if o.role == "NONE":
        return
    col = layout.column(align=True)
    if o.role == "SOFT_BODY":
        col.prop(o, "stiffness")
        col.prop(o, "density")
        col.prop(o, "damping")
        col.prop(o, "bounce")
    col.prop(o, "friction")
    if o.role != "SOFT_BODY":
        return
    layout.prop(o, "self_collision")
    layout.prop_search(o, "pin_group", obj, "vertex_groups", text="Pin Group")
    box = layout.box()
    box.label(text="Particles (0 = from mesh size)")
    col = box.column(align=True)
    col.prop(o, "max_radius")
    col.prop(o, "num_candidate_centers")
    col.prop(o, "max_distance_neighbors")
    col.prop(o, "max_num_neighbors")
    row = box.row()
    row.operator("opd.generate", icon="MESH_UVSPHERE")
    if o.particle_count:
        box.label(text=f"{o.particle_count} particles")


def _draw_scene(layout: Any, scene: Any, obj: Any) -> None:
    s = scene.opd
    col = layout.column(align=True)
    row = col.row(align=True)
    row.prop(scene, "frame_start", text="Start")
    row.prop(scene, "frame_end", text="End")
    col.prop(s, "substeps")
    col.prop(s, "iterations")
    layout.prop(s, "gravity")
    row = layout.row(align=True)
    row.prop(s, "use_ground")
    sub = row.row()
    sub.enabled = s.use_ground
    sub.prop(s, "ground_height", text="Height")
    layout.prop(s, "output", expand=True)
    if obj is not None and obj.type == "MESH" and s.output == "SHAPE_KEYS":
        frames = scene.frame_end - scene.frame_start + 1
        mb = 1.6 * (len(obj.data.vertices) / 1000.0) * (frames / 100.0)
        if mb > SHAPE_KEY_WARN_MB:
            layout.label(text=f"Shape keys: ~{mb:.0f} MB of .blend; Point Cache is lighter", icon="ERROR")
    if s.is_baking:
        layout.label(text=s.status or "Baking...", icon="TIME")
        return
    row = layout.row(align=True)
    row.scale_y = 1.3
    row.operator("opd.bake", icon="PHYSICS")
    row.operator("opd.free_bake", icon="TRASH")
    row = layout.row(align=True)
    row.operator("opd.bake", text="Bake All").all = True
    row.operator("opd.info", icon="INFO")
    if obj is not None and obj.opd.last_report:
        layout.label(text=obj.opd.last_report)
    _draw_report(layout, s)


def _draw_report(layout: Any, s: Any) -> None:
    """The quality report: its settings, button, last table, plot and recommendation."""
    import json

    box = layout.box()
    box.label(text="Quality Report (error against run time)", icon="GRAPH")
    col = box.column(align=True)
    col.prop(s, "report_tolerance")
    col.prop(s, "report_max_substeps")
    col.prop(s, "report_max_iterations")
    col.prop(s, "report_frames")
    box.operator("opd.report", icon="GRAPH")
    if not s.report_json:
        return
    doc = json.loads(s.report_json)
    grid = box.grid_flow(columns=3, even_columns=True, align=True)
    for head in ("setting", "time s", "error %"):
        grid.label(text=head)
    for r in doc["rows"]:
        grid.label(text=r["label"] + (" *" if r["pareto"] else ""))
        grid.label(text=f"{r['seconds']:.3g}")
        grid.label(text=f"{r['rms_worst_pct']:.3g}")
    if not doc["converged"]:
        box.label(text=f"Reference not converged ({doc['reference_error_pct']:.2g} %)", icon="ERROR")
    rec = doc.get("recommendation")
    if rec:
        box.label(text=f"Recommended: {rec['substeps']} substeps × {rec['iterations']} iterations", icon="CHECKMARK")
        box.operator("opd.apply_recommendation", icon="CHECKMARK")
    img = bpy.data.images.get("OPD Quality Report")
    if img is not None:
        img.preview_ensure()
        box.template_icon(icon_value=img.preview.icon_id, scale=12.0)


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
        layout.use_property_split = True
        layout.use_property_decorate = False
        _draw_object(layout, context.object)
        layout.separator()
        layout.label(text="Scene", icon="SCENE_DATA")
        _draw_scene(layout, context.scene, context.object)


class OPD_PT_sidebar(bpy.types.Panel):
    """OPD in the 3D view's sidebar (N panel)"""

    bl_idname = "OPD_PT_sidebar"
    bl_label = "OPD"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "OPD"

    def draw(self, context: Any) -> None:
        layout: Any = self.layout
        obj = context.object
        if obj is not None and obj.type == "MESH":
            _draw_object(layout, obj)
        else:
            layout.label(text="Select a mesh object")
        layout.separator()
        _draw_scene(layout, context.scene, obj)


classes = (OPD_PT_physics, OPD_PT_sidebar)
