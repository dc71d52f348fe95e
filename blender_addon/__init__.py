"""OPD: soft and rigid bodies with oriented particles (Müller & Chentanez 2011) for Blender.

This module only registers. Properties, panels and operators live in their own modules; numpy,
numba and the bundled ``opd_core`` are imported on first use, so enabling the add-on is fast.
"""

from __future__ import annotations

import bpy

bl_info = {
    "name": "OPD Oriented Particles",
    "author": "OPD contributors",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "Properties ▸ Physics ▸ OPD, and 3D View ▸ Sidebar ▸ OPD",
    "description": "Soft and rigid bodies simulated with oriented particles, baked to shape keys or a PC2 point cache",
    "doc_url": "",
    "category": "Physics",
}

from . import env, jobs, operators, panels, properties  # noqa: E402

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(
    properties.classes + operators.classes + panels.classes
)


def register() -> None:
    env.configure_numba_cache()  # before anything can import numba
    _register_classes()
    properties.register_properties()
    # (the stubs type header draw functions as (context); Blender calls them with (header, context))
    bpy.types.STATUSBAR_HT_header.append(jobs.draw_status_bar)  # type: ignore[arg-type]


def unregister() -> None:
    bpy.types.STATUSBAR_HT_header.remove(jobs.draw_status_bar)  # type: ignore[arg-type]
    properties.unregister_properties()
    _unregister_classes()
