"""Blender data ↔ core arrays, and the frame ↔ shape-key mapping.

The functions at the top are pure (numpy and the core's numpy-free modules) and tested without
Blender. The readers take Blender objects but only use ``foreach_get`` and plain attributes, so
any object with the same attributes works. Nothing here imports ``bpy``. Geometry that is not
Blender's (transforms, rotations, the ellipsoid preview) is the core's.
"""

from __future__ import annotations

import re
from typing import Any, Iterable, Sequence

import numpy as np

from . import env

from .stack import KEY_PREFIX, MODIFIER_NAME, is_opd_key  # noqa: F401  (OPD's names: numpy-free)

CACHE_DIR = "//opd_cache/"


# ------------------------------------------------------------------ pure helpers (no Blender)
def key_name(frame: int) -> str:
    """Name of the shape key holding baked ``frame`` (sorts in frame order up to 99999)."""
    return f"{KEY_PREFIX}{frame:05d}" if frame >= 0 else f"{KEY_PREFIX}m{-frame:04d}"


def key_data_path(name: str) -> str:
    """F-curve data path of a shape key's value on the ``Key`` datablock."""
    return f'key_blocks["{name}"].value'


def is_opd_data_path(path: str) -> bool:
    m = re.fullmatch(r'key_blocks\["(.*)"\]\.value', path)
    return m is not None and is_opd_key(m.group(1))


def key_value_keyframes(frame: int, first: int, last: int) -> list[tuple[float, float]]:
    """Keyframes (frame, value) of the key for ``frame`` so that exactly it is on at ``frame``.

    Used with CONSTANT interpolation: value 1 from ``frame`` up to (not including) ``frame + 1``
    and 0 around it. The first key has no leading 0 and the last no trailing 0, so with constant
    extrapolation the first baked frame shows before the range and the last one after it.
    """
    points: list[tuple[float, float]] = []
    if frame > first:
        points.append((float(frame - 1), 0.0))
    points.append((float(frame), 1.0))
    if frame < last:
        points.append((float(frame + 1), 0.0))
    return points


def parse_frames(text: str) -> tuple[int, int]:
    """``"1-48"`` → (1, 48); ``"12"`` → (12, 12). Raises ``ValueError`` with the fix."""
    m = re.fullmatch(r"\s*(-?\d+)\s*(?:(?:-|\.\.|:)\s*(-?\d+))?\s*", text)
    if m is None:
        raise ValueError(f"--frames {text!r} is not a frame range; write it as START-END, e.g. 1-48")
    start = int(m.group(1))
    end = int(m.group(2)) if m.group(2) is not None else start
    if end < start:
        raise ValueError(f"--frames {text!r} ends before it starts; write START-END with START <= END")
    return start, end


def parse_names(values: Iterable[str]) -> list[str]:
    """``["A,B", "C"]`` → ``["A", "B", "C"]`` (object names may be given either way)."""
    names: list[str] = []
    for value in values:
        names.extend(n.strip() for n in value.split(",") if n.strip())
    return names


def matrix_to_array(matrix: Any) -> np.ndarray:
    """A ``mathutils.Matrix`` (or nested sequence) as a (4, 4) float64 array."""
    arr = np.array([list(row) for row in matrix], dtype=np.float64)
    if arr.shape != (4, 4):
        raise ValueError(f"expected a 4x4 matrix, got shape {arr.shape}")
    return arr


def cache_file_rel(object_name: str) -> str:
    """Blend-relative path of an object's point cache (the core's portable file-name rule)."""
    return f"{CACHE_DIR}{env.light_core_module('filenames').safe_file_name(object_name)}.pc2"


def frames_to_positions(frames: np.ndarray, vertex_count: int, object_name: str) -> np.ndarray:
    """Check (F, V, 3) baked positions against the mesh; returns them as contiguous float32.

    Raises the core's ``InputError`` if they do not fit: the user edited the mesh during the bake.
    """
    arr = np.asarray(frames)
    if arr.ndim != 3 or arr.shape[1:] != (vertex_count, 3):
        raise env.light_core_module("errors").InputError(
            f"{object_name}: the baked cache has shape {arr.shape} but the mesh has {vertex_count} "
            f"vertices; the mesh changed since the bake, bake again"
        )
    return np.ascontiguousarray(arr, dtype=np.float32)


def shape_key_cost_mb(frames: int, vertices: int) -> float:
    """Approximate .blend size of shape-key output (measured: ~1.6 MB per 1k vertices per 100 frames)."""
    return 1.6 * (vertices / 1000.0) * (frames / 100.0)


# ------------------------------------------------------------------ Blender data → arrays
def mesh_vertices(mesh: Any) -> np.ndarray:
    """Rest vertex positions (V, 3) float64 in the object's local space.

    Uses the reference (Basis) shape key when the mesh has shape keys: ``mesh.vertices`` can hold
    the positions of another key while it is being edited.
    """
    keys = getattr(mesh, "shape_keys", None)
    source = keys.reference_key.data if keys is not None and keys.reference_key is not None else mesh.vertices
    n = len(mesh.vertices)
    flat = np.empty(n * 3, dtype=np.float32)
    source.foreach_get("co", flat)
    return flat.reshape(n, 3).astype(np.float64)


def mesh_triangles(mesh: Any) -> np.ndarray:
    """Triangles (F, 3) int64 of the mesh (n-gons triangulated by Blender)."""
    mesh.calc_loop_triangles()
    n = len(mesh.loop_triangles)
    flat = np.empty(n * 3, dtype=np.int32)
    mesh.loop_triangles.foreach_get("vertices", flat)
    return flat.reshape(n, 3).astype(np.int64)


def group_vertices(obj: Any, group_name: str, threshold: float = 0.5) -> np.ndarray | None:
    """Indices of vertices with weight > ``threshold`` in the named vertex group, or None."""
    if not group_name:
        return None
    group = obj.vertex_groups.get(group_name)
    if group is None:
        raise KeyError(group_name)
    index = group.index
    picked = [
        v.index for v in obj.data.vertices
        if any(g.group == index and g.weight > threshold for g in v.groups)
    ]
    return np.array(picked, dtype=np.int64)


def group_weights(obj: Any, group_name: str, default: float) -> np.ndarray:
    """(V,) float64: each vertex's weight in the named vertex group, ``default`` for the vertices
    outside it. Raises ``KeyError`` when the group does not exist."""
    group = obj.vertex_groups.get(group_name)
    if group is None:
        raise KeyError(group_name)
    index = group.index
    weights = np.full(len(obj.data.vertices), float(default))
    for v in obj.data.vertices:
        for g in v.groups:
            if g.group == index:
                weights[v.index] = g.weight
                break
    return weights


def evaluated_positions(evaluated_obj: Any) -> np.ndarray:
    """(V, 3) float32 vertex positions of an evaluated mesh object (after its modifiers), local.

    Blender 3.5+ keeps positions in the ``position`` attribute, which ``foreach_get`` copies 15×
    faster than ``vertices``' ``co`` (0.6 against 9 ms for 100k vertices in 5.0.1); 3.4 reads a
    temporary ``to_mesh()``."""
    mesh = evaluated_obj.data
    attrs = getattr(mesh, "attributes", None)
    pos = attrs.get("position") if attrs is not None else None
    if pos is not None and pos.domain == "POINT" and pos.data_type == "FLOAT_VECTOR":
        flat = np.empty(len(pos.data) * 3, dtype=np.float32)
        pos.data.foreach_get("vector", flat)
        return flat.reshape(-1, 3)
    temp = evaluated_obj.to_mesh()
    try:
        return get_positions(temp.vertices, len(temp.vertices))
    finally:
        evaluated_obj.to_mesh_clear()


def set_positions(collection: Any, positions: np.ndarray) -> None:
    """``foreach_set`` (V, 3) positions into ``mesh.vertices`` or ``key_block.data``."""
    collection.foreach_set("co", np.ascontiguousarray(positions, dtype=np.float32).ravel())


def get_positions(collection: Any, count: int) -> np.ndarray:
    flat = np.empty(count * 3, dtype=np.float32)
    collection.foreach_get("co", flat)
    return flat.reshape(count, 3)


def flat_keyframes(points: Sequence[tuple[float, float]]) -> np.ndarray:
    return np.asarray(points, dtype=np.float32).ravel()
