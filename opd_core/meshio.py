"""Triangle meshes in, as plain arrays: files through trimesh, or arrays from Blender.

A :class:`Mesh` is the generator's input: ``vertices`` (V, 3) float64 metres and ``faces``
(F, 3) int64 triangles. Quads and n-gons are triangulated as fans. Nothing is welded, repaired
or re-oriented here: the generator's inside test (generalized winding numbers) works on
unwelded soups, holes and non-manifold edges as they are, and changing the input would make
round trips through Blender harder to reason about.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .errors import FileFormatError, InputError

#: File suffixes :func:`load_mesh` reads (through trimesh).
MESH_SUFFIXES = (".ply", ".obj", ".stl", ".off", ".glb", ".gltf")


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh.

    Attributes
    ----------
    vertices : (V, 3) float64
        Vertex positions, metres.
    faces : (F, 3) int64
        Triangles as vertex indices, 0 <= index < V.
    """

    vertices: np.ndarray
    faces: np.ndarray

    @classmethod
    def from_arrays(cls, vertices: Any, faces: Any, name: str = "mesh") -> "Mesh":
        """Check and convert user arrays.

        Parameters
        ----------
        vertices : array_like (V, 3)
            Positions in metres; must be finite.
        faces : array_like (F, k) or sequence of polygons
            Triangles, quads or n-gons (lists of at least 3 vertex indices); polygons are
            triangulated as fans around their first vertex.
        name : str
            How the mesh is named in error messages.

        Raises
        ------
        InputError
            Naming the bad array, the bad value and the fix.
        """
        try:
            v = np.array(vertices, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InputError(f"{name}: vertices cannot be read as numbers ({exc}); pass a (V, 3) array") from None
        if v.ndim != 2 or v.shape[1] != 3:
            raise InputError(f"{name}: vertices have shape {v.shape}; expected (V, 3) positions in metres")
        if v.shape[0] == 0:
            raise InputError(f"{name}: the mesh has no vertices; give a mesh with at least one triangle")
        bad = ~np.isfinite(v)
        if bad.any():
            i = int(np.argwhere(bad)[0][0])
            raise InputError(
                f"{name}: vertex {i} = {v[i].tolist()} is not finite (NaN or Inf); "
                f"fix or delete that vertex before generating"
            )
        f = _triangulate(faces, name)
        if f.shape[0] == 0:
            raise InputError(f"{name}: the mesh has no faces; give a mesh with at least one triangle")
        if f.min() < 0 or f.max() >= v.shape[0]:
            j = int(np.argwhere((f < 0) | (f >= v.shape[0]))[0][0])
            raise InputError(
                f"{name}: face {j} = {f[j].tolist()} uses a vertex index outside 0..{v.shape[0] - 1}; "
                f"fix the face list"
            )
        v.setflags(write=False)
        f.setflags(write=False)
        return cls(v, f)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) lower and upper corner of the axis-aligned bounding box, metres."""
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])


def _triangulate(faces: Any, name: str) -> np.ndarray:
    """Faces as an (F, 3) int64 array; rows of k > 3 vertices (or ragged polygons) as fans."""
    if isinstance(faces, np.ndarray) and faces.ndim == 2:
        arr = faces
        if arr.size and arr.dtype.kind == "f":
            if not np.all(np.isfinite(arr)) or not np.all(arr == np.round(arr)):
                raise InputError(f"{name}: face indices must be whole numbers; pass an integer array")
        elif arr.size and arr.dtype.kind not in "iu":
            raise InputError(f"{name}: faces of dtype {arr.dtype} are not vertex indices; pass integers")
        polys: Sequence[Sequence[int]] = arr.astype(np.int64)
        if arr.shape[1] == 3:
            return np.ascontiguousarray(polys, dtype=np.int64)
        if arr.shape[1] < 3 and arr.shape[0] > 0:
            raise InputError(f"{name}: faces have {arr.shape[1]} vertices each; a face needs at least 3")
    else:
        polys = list(faces) if faces is not None else []
    tris: list[tuple[int, int, int]] = []
    for j, poly in enumerate(polys):
        try:
            p = [int(k) for k in poly]
        except (TypeError, ValueError):
            raise InputError(f"{name}: face {j} = {poly!r} is not a list of vertex indices") from None
        if len(p) < 3:
            raise InputError(f"{name}: face {j} = {p} has {len(p)} vertices; a face needs at least 3")
        tris.extend((p[0], p[k], p[k + 1]) for k in range(1, len(p) - 1))
    return np.array(tris, dtype=np.int64).reshape(-1, 3)


def load_mesh(path: str | os.PathLike[str]) -> Mesh:
    """Read a mesh file (ply, obj, stl, off, glb, gltf) as one :class:`Mesh`.

    Multi-part files and glTF scenes are concatenated in world space (scene transforms
    applied). Vertices are not merged: soups stay soups.

    Raises
    ------
    FileFormatError
        Missing file, unknown suffix, or a file trimesh cannot parse.
    InputError
        The file parsed but holds no usable triangles or has non-finite coordinates.
    """
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"mesh file {str(path)!r} does not exist; check the path")
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise FileFormatError(
            f"mesh file {str(path)!r} has suffix {suffix!r}; use one of {', '.join(MESH_SUFFIXES)}"
        )
    import trimesh  # heavy; only needed for files

    try:
        loaded = trimesh.load(str(path), process=False, force=None)
    except Exception as exc:  # trimesh raises many kinds of errors for bad files
        raise FileFormatError(f"mesh file {str(path)!r} cannot be read ({type(exc).__name__}: {exc})") from None
    parts: list[tuple[np.ndarray, np.ndarray]] = []
    if isinstance(loaded, trimesh.Scene):
        for node in loaded.graph.nodes_geometry:
            transform, geom_name = loaded.graph[node]
            geom = loaded.geometry.get(geom_name)
            if isinstance(geom, trimesh.Trimesh) and len(geom.faces):
                v = np.asarray(geom.vertices, dtype=np.float64)
                v = v @ np.asarray(transform)[:3, :3].T + np.asarray(transform)[:3, 3]
                parts.append((v, np.asarray(geom.faces, dtype=np.int64)))
    elif isinstance(loaded, trimesh.Trimesh):
        parts.append((np.asarray(loaded.vertices, np.float64), np.asarray(loaded.faces, np.int64)))
    if not parts:
        raise InputError(f"mesh file {str(path)!r} has no triangles (point cloud or empty); export the surface")
    offsets = np.cumsum([0] + [p[0].shape[0] for p in parts])
    vertices = np.concatenate([p[0] for p in parts])
    faces = np.concatenate([p[1] + off for p, off in zip(parts, offsets[:-1])])
    return Mesh.from_arrays(vertices, faces, name=f"mesh file {path.name!r}")
