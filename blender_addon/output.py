"""Writing baked frames into Blender and removing exactly what OPD wrote.

:func:`write_bake` replaces an object's OPD output with a finished bake, as shape keys or as a
PC2 file next to the .blend played by a Mesh Cache modifier; :func:`remove_outputs` frees it.

Shape keys are written with ``foreach_set`` and keyed with F-curves built directly (no
operators), on both keyframe APIs: ``Action.fcurves`` (Blender < 4.4) and layered actions with
slots and channel bags (4.4+, the only one in 5.0). Everything OPD creates is recognisable by
name (:data:`convert.KEY_PREFIX`, :data:`convert.MODIFIER_NAME`) plus the bookkeeping in
``obj.opd``; user keys, modifiers and animation are never touched.
"""

from __future__ import annotations

import os
import shutil
from typing import Any

import bpy
import numpy as np

from . import convert


# ------------------------------------------------------------------ F-curves on both APIs
def _fcurves(id_data: Any, create: bool) -> Any:
    """The F-curve collection that animates ``id_data``, or None (created on demand)."""
    anim = id_data.animation_data
    if anim is None:
        if not create:
            return None
        anim = id_data.animation_data_create()
    action = anim.action
    if action is None:
        if not create:
            return None
        action = bpy.data.actions.new(name=f"OPD {id_data.name}")
        anim.action = action
    if hasattr(action, "layers"):  # layered actions (4.4+; the only kind in 5.0)
        from bpy_extras import anim_utils

        slot = anim.action_slot
        if slot is None:
            if not create:
                return None
            slot = action.slots.new(id_type=id_data.id_type, name=id_data.name)
            anim.action_slot = slot
        bag: Any
        if create:
            bag = anim_utils.action_ensure_channelbag_for_slot(action, slot)
        else:
            bag = anim_utils.action_get_channelbag_for_slot(action, slot)
        return None if bag is None else bag.fcurves
    return action.fcurves


def key_shape_keys(key: Any, names_frames: list[tuple[str, int]], first: int, last: int) -> None:
    """Key each ``(name, frame)`` shape key so that it is fully on at its frame only."""
    fcurves = _fcurves(key, create=True)
    for name, frame in names_frames:
        path = convert.key_data_path(name)
        old = fcurves.find(path)
        if old is not None:
            fcurves.remove(old)
        fc = fcurves.new(path)
        points = convert.key_value_keyframes(frame, first, last)
        fc.keyframe_points.add(len(points))
        fc.keyframe_points.foreach_set("co", convert.flat_keyframes(points))
        for kp in fc.keyframe_points:
            kp.interpolation = "CONSTANT"
        fc.update()


def _remove_opd_fcurves(key: Any) -> None:
    fcurves = _fcurves(key, create=False)
    if fcurves is None:
        return
    for fc in [fc for fc in fcurves if convert.is_opd_data_path(fc.data_path)]:
        fcurves.remove(fc)


def _action_is_empty(action: Any) -> bool:
    if hasattr(action, "layers"):
        return all(len(bag.fcurves) == 0 for layer in action.layers for strip in layer.strips for bag in strip.channelbags)
    return len(action.fcurves) == 0


# ------------------------------------------------------------------ shape keys
def write_shape_keys(obj: Any, positions: np.ndarray, start_frame: int) -> None:
    """Add one shape key per frame of (F, V, 3) ``positions`` (object space) and key them.

    Call :func:`remove_outputs` first; this assumes no OPD keys exist.
    """
    mesh = obj.data
    frames = convert.frames_to_positions(positions, len(mesh.vertices), obj.name)
    if mesh.shape_keys is None:
        obj.shape_key_add(name="Basis", from_mix=False)
        obj.opd.created_basis = True
    key = mesh.shape_keys
    had_action = key.animation_data is not None and key.animation_data.action is not None
    reference = key.reference_key
    last = start_frame + len(frames) - 1
    names_frames = []
    for i, pos in enumerate(frames):
        name = convert.key_name(start_frame + i)
        block = obj.shape_key_add(name=name, from_mix=False)
        convert.set_positions(block.data, pos)
        block.relative_key = reference
        block.value = 0.0
        block.slider_max = 1.0
        names_frames.append((name, start_frame + i))
    key_shape_keys(key, names_frames, start_frame, last)
    if not had_action:
        obj.opd.created_action = key.animation_data.action.name
    obj.opd.baked_frames = len(frames)


def remove_shape_keys(obj: Any) -> int:
    """Remove OPD's shape keys, their F-curves, and the Basis/action if OPD made them."""
    mesh = obj.data
    key = mesh.shape_keys
    if key is None:
        obj.opd.created_basis = False
        return 0
    _remove_opd_fcurves(key)
    anim = key.animation_data
    if anim is not None and anim.action is not None and obj.opd.created_action == anim.action.name:
        action = anim.action
        if _action_is_empty(action):
            anim.action = None
            if action.users == 0:
                bpy.data.actions.remove(action)
            if anim.action is None and not anim.drivers and len(anim.nla_tracks) == 0:
                key.animation_data_clear()
    obj.opd.created_action = ""
    blocks = [kb for kb in key.key_blocks if convert.is_opd_key(kb.name)]
    for kb in blocks:
        obj.shape_key_remove(kb)
    key = mesh.shape_keys
    if obj.opd.created_basis and key is not None and len(key.key_blocks) == 1 and key.animation_data is None:
        obj.shape_key_remove(key.key_blocks[0])
    obj.opd.created_basis = False
    return len(blocks)


# ------------------------------------------------------------------ point cache
def _move_modifier(obj: Any, mod: Any, index: int) -> None:
    current = list(obj.modifiers).index(mod)
    if current == index:
        return
    if hasattr(obj.modifiers, "move"):  # 4.x+
        obj.modifiers.move(current, index)
        return
    with bpy.context.temp_override(object=obj, active_object=obj):  # 3.x has no API call
        bpy.ops.object.modifier_move_to_index(modifier=mod.name, index=index)


def attach_point_cache(obj: Any, rel_path: str, start_frame: int, index: int = 0) -> Any:
    """Add the Mesh Cache modifier that plays ``rel_path`` (PC2) from ``start_frame`` at
    ``index`` in the stack: first, or right after the modifiers that deform the mesh the body
    was simulated from (:func:`.evaluated.cache_index`), whose result it overwrites."""
    mod = obj.modifiers.new(name=convert.MODIFIER_NAME, type="MESH_CACHE")
    # off until it is in place: evaluated after a modifier that changes the vertex count it
    # would flag a (harmless, but alarming) "vertex count mismatch"
    mod.show_viewport = False
    mod.show_render = False
    mod.cache_format = "PC2"
    mod.filepath = rel_path
    mod.time_mode = "FRAME"
    mod.play_mode = "SCENE"
    mod.frame_start = float(start_frame)
    mod.frame_scale = 1.0
    mod.deform_mode = "OVERWRITE"
    mod.interpolation = "NONE"  # baked frames exactly, no resampling
    mod.forward_axis = "POS_Y"
    mod.up_axis = "POS_Z"
    _move_modifier(obj, mod, index)
    mod.show_viewport = True
    mod.show_render = True
    obj.opd.cache_file = rel_path
    return mod


def opd_modifiers(obj: Any) -> list[Any]:
    return [m for m in obj.modifiers if m.type == "MESH_CACHE" and m.name.startswith(convert.MODIFIER_NAME)]


def remove_point_cache(obj: Any, delete_file: bool = True) -> int:
    mods = opd_modifiers(obj)
    for mod in mods:
        obj.modifiers.remove(mod)
    if delete_file and obj.opd.cache_file:
        path = bpy.path.abspath(obj.opd.cache_file)
        if os.path.isfile(path):
            os.remove(path)
    obj.opd.cache_file = ""
    return len(mods)


# ------------------------------------------------------------------ all of it
def write_bake(obj: Any, mode: str, pc2_path: str, positions: np.ndarray, start_frame: int, blend_dir: str,
               index: int = 0) -> None:
    """Replace OPD's output of ``obj`` with a bake of (F, V, 3) object-space ``positions``.

    Parameters
    ----------
    mode : str
        ``"POINT_CACHE"``: ``pc2_path`` (the bake's file of the same frames) is copied to
        ``blend_dir/opd_cache/`` and played by a Mesh Cache modifier; ``"SHAPE_KEYS"``: one shape
        key per frame.
    start_frame : int
        Scene frame of ``positions[0]``.
    blend_dir : str
        Folder of the saved .blend (point cache only).
    index : int
        Where the Mesh Cache modifier goes in the stack (point cache only).
    """
    if mode != "POINT_CACHE":
        remove_outputs(obj)
        write_shape_keys(obj, positions, start_frame)
        return
    rel = convert.cache_file_rel(obj.name)
    final = os.path.join(blend_dir, rel[2:])
    os.makedirs(os.path.dirname(final), exist_ok=True)
    # copy beside the target first, then swap it in with one rename: a failed copy leaves the
    # old cache playing; the old file is deleted only if it is not the one being replaced
    tmp = final + ".opd-new"
    shutil.copyfile(pc2_path, tmp)
    old = os.path.abspath(bpy.path.abspath(obj.opd.cache_file or rel))
    remove_outputs(obj, delete_file=old != os.path.abspath(final))
    os.replace(tmp, final)
    attach_point_cache(obj, rel, start_frame, index)
    obj.opd.baked_frames = len(positions)


def remove_outputs(obj: Any, delete_file: bool = True) -> None:
    """Free bake: remove OPD's keys, modifier, cache file and bookkeeping; nothing else."""
    remove_shape_keys(obj)
    remove_point_cache(obj, delete_file=delete_file)
    obj.opd.baked_frames = 0
