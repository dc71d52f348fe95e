"""OPD's own data by name, and the modifier stack a body is simulated from: numpy-free (the
panels use it while drawing).

A body is simulated from its mesh after the leading run of modifiers that keep its vertices
(:func:`cache_index`); OPD's Mesh Cache goes right there (:mod:`.output`), the rest of the stack
applies on top of the simulated mesh (:mod:`.evaluated` reads it so).
"""

from __future__ import annotations

import re
from typing import Any

#: Every shape key, modifier and file OPD makes carries this prefix; nothing else is touched.
KEY_PREFIX = "OPD."
MODIFIER_NAME = "OPD Cache"


def is_opd_key(name: str) -> bool:
    return re.fullmatch(re.escape(KEY_PREFIX) + r"(m?\d{4,5})", name) is not None


#: Modifier types that move vertices and keep them (Blender's "deform only" modifiers): the
#: simulation starts after the leading run of them, and OPD's Mesh Cache goes right after.
MOVING_MODIFIERS = frozenset({
    "ARMATURE", "CAST", "CLOTH", "COLLISION", "CORRECTIVE_SMOOTH", "CURVE", "DISPLACE", "HOOK",
    "LAPLACIANDEFORM", "LAPLACIANSMOOTH", "LATTICE", "MESH_CACHE", "MESH_DEFORM", "SHRINKWRAP",
    "SIMPLE_DEFORM", "SMOOTH", "SOFT_BODY", "SURFACE_DEFORM", "WARP", "WAVE",
})
#: Modifier types that change neither the vertices nor their positions (normals, UVs, weights):
#: they may stand between deforming ones without ending the run.
KEEPING_MODIFIERS = frozenset({
    "DATA_TRANSFER", "NORMAL_EDIT", "UV_PROJECT", "UV_WARP", "VERTEX_WEIGHT_EDIT",
    "VERTEX_WEIGHT_MIX", "VERTEX_WEIGHT_PROXIMITY", "WEIGHTED_NORMAL",
})


# ------------------------------------------------------------------ the modifier stack
def is_opd_modifier(mod: Any) -> bool:
    return bool(mod.type == "MESH_CACHE" and mod.name.startswith(MODIFIER_NAME))


def user_modifiers(obj: Any) -> list[Any]:
    return [m for m in obj.modifiers if not is_opd_modifier(m)]


def cache_index(obj: Any) -> int:
    """Where OPD's Mesh Cache goes among the object's modifiers (OPD's own left out): after the
    last enabled deforming modifier of the leading run that keeps the mesh's vertices; 0 (first)
    when there is none."""
    cut = 0
    for i, mod in enumerate(user_modifiers(obj)):
        if not mod.show_viewport or mod.type in KEEPING_MODIFIERS:
            continue
        if mod.type not in MOVING_MODIFIERS:
            break
        cut = i + 1
    return cut


def deformers(obj: Any) -> list[str]:
    """What can deform the body's mesh before its cache: the enabled deforming modifiers in
    front of it ("Armature", "Bend (Simple Deform)") and the user's shape keys."""
    names = []
    for m in user_modifiers(obj)[:cache_index(obj)]:
        if m.show_viewport and m.type in MOVING_MODIFIERS:
            kind = m.type.replace("_", " ").title()
            names.append(m.name if m.name == kind else f"{m.name} ({kind})")
    if user_shape_keys(obj):
        names.append("shape keys")
    return names


def user_shape_keys(obj: Any) -> list[Any]:
    """The mesh's shape keys that are not OPD's and not the reference (Basis) key."""
    keys = getattr(obj.data, "shape_keys", None)
    if keys is None:
        return []
    ref = keys.reference_key
    return [kb for kb in keys.key_blocks if not is_opd_key(kb.name) and kb != ref]


def can_deform(obj: Any, whole_stack: bool) -> bool:
    """Whether anything can make the evaluated mesh differ between frames (else only its
    matrix is read per frame)."""
    if user_shape_keys(obj):
        return True
    mods = [m for m in user_modifiers(obj) if m.show_viewport]
    return bool(mods) if whole_stack else cache_index(obj) > 0
