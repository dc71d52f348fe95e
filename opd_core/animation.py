"""Animation of a body or a collider: where the scene puts it at every frame.

An animation (an ``.npz`` file, no pickle, or built in code) holds ``frames`` (F,), the scene
frame of each row, strictly increasing, and either

- ``matrix_world`` (F, 4, 4): the object's local → world map at each row (keyframes, parents,
  constraints), or
- ``vertices`` (F, V, 3): the world-space vertices at each row (an armature or any other
  deformation; V is the mesh's vertex count; float32 or float64).

Between rows every point moves linearly (the points are interpolated, not the matrices, so a
frame's row is met exactly); before the first row the first holds, after the last the last.
Frames are scene frames (floats: a substep lies between two), converted from simulated time
by the bake (:meth:`frame_at`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import FileFormatError, InputError

#: The arrays an animation file may hold.
ANIMATION_KEYS = ("frames", "matrix_world", "vertices")


@dataclass(frozen=True, eq=False)
class Animation:
    """Rows of world positions over scene frames (see the module docstring)."""

    frames: np.ndarray
    matrix_world: np.ndarray | None = None
    vertices: np.ndarray | None = None
    source: str = "animation"

    def __post_init__(self) -> None:
        where = self.source
        try:
            frames = np.array(self.frames, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise InputError(f"{where}: frames must be a 1-D array of frame numbers") from None
        if frames.size < 1 or not np.all(np.isfinite(frames)):
            raise InputError(f"{where}: frames must hold at least one finite frame number")
        if frames.size > 1 and not np.all(np.diff(frames) > 0.0):
            raise InputError(f"{where}: frames must be strictly increasing (one row per frame)")
        object.__setattr__(self, "frames", frames)
        if (self.matrix_world is None) == (self.vertices is None):
            raise InputError(f"{where}: give either matrix_world (F, 4, 4) or vertices (F, V, 3)")
        f = frames.size
        if self.matrix_world is not None:
            m = np.array(self.matrix_world, dtype=np.float64)
            if m.shape != (f, 4, 4) or not np.all(np.isfinite(m)):
                raise InputError(
                    f"{where}: matrix_world must be a finite ({f}, 4, 4) array (one matrix per "
                    f"frame), got shape {m.shape}")
            if np.any(np.abs(np.linalg.det(m[:, :3, :3])) < 1e-12):
                raise InputError(f"{where}: matrix_world has a singular matrix (zero scale?)")
            object.__setattr__(self, "matrix_world", m)
        else:
            # float32 rows stay float32 (what Blender gives; 100k vertices × 250 frames is
            # 300 MB so), without a copy
            v = np.asarray(self.vertices)
            if v.dtype not in (np.float32, np.float64):
                try:
                    v = v.astype(np.float64)
                except (TypeError, ValueError):
                    raise InputError(f"{where}: vertices must be numbers") from None
            if v.ndim != 3 or v.shape[0] != f or v.shape[2] != 3 or not np.all(np.isfinite(v)):
                raise InputError(
                    f"{where}: vertices must be a finite ({f}, V, 3) array (world vertices per "
                    f"frame), got shape {v.shape}")
            object.__setattr__(self, "vertices", v)

    # ------------------------------------------------------------------ files
    @classmethod
    def load(cls, path: str | os.PathLike[str], where: str = "") -> "Animation":
        """Read an ``.npz`` animation (``frames`` and ``matrix_world`` or ``vertices``)."""
        path = Path(path)
        label = f"{where}: animation {str(path)!r}" if where else f"animation {str(path)!r}"
        if not path.is_file():
            raise FileFormatError(f"{label} does not exist; check the path")
        try:
            with np.load(path, allow_pickle=False) as data:
                extra = sorted(set(data.files) - set(ANIMATION_KEYS))
                if extra:
                    raise FileFormatError(
                        f"{label}: unknown arrays {extra}; an animation holds "
                        f"{', '.join(ANIMATION_KEYS)}")
                if "frames" not in data.files:
                    raise FileFormatError(f"{label}: has no 'frames' array (the frame of each row)")
                arrays = {k: data[k] for k in data.files}
        except (OSError, ValueError) as exc:
            raise FileFormatError(f"{label} is not a readable .npz file: {exc}") from None
        return cls(arrays["frames"], arrays.get("matrix_world"), arrays.get("vertices"), label)

    def save(self, path: str | os.PathLike[str]) -> Path:
        path = Path(path)
        arrays: dict[str, Any] = {"frames": self.frames}
        if self.matrix_world is not None:
            arrays["matrix_world"] = self.matrix_world
        else:
            arrays["vertices"] = self.vertices
        with open(path, "wb") as f:
            np.savez(f, **arrays)
        return path

    # ------------------------------------------------------------------ sampling
    @property
    def vertex_count(self) -> int | None:
        """V of a vertex animation; None for a matrix one."""
        return None if self.vertices is None else int(self.vertices.shape[1])

    def _rows(self, frame: float) -> tuple[int, int, float]:
        """The two rows around ``frame`` and the weight of the second."""
        frames = self.frames
        if frame <= frames[0]:
            return 0, 0, 0.0
        if frame >= frames[-1]:
            last = frames.size - 1
            return last, last, 0.0
        hi = int(np.searchsorted(frames, frame, side="right"))
        lo = hi - 1
        return lo, hi, float((frame - frames[lo]) / (frames[hi] - frames[lo]))

    def points(self, frame: float, local: np.ndarray | None = None) -> np.ndarray:
        """World positions at ``frame``: of the ``local`` points (N, 3) under ``matrix_world``,
        or the animated vertices (V, 3) of a vertex animation (``local`` ignored)."""
        lo, hi, t = self._rows(frame)
        if self.vertices is not None:
            a = self.vertices[lo].astype(np.float64)
            return a if t == 0.0 else (1.0 - t) * a + t * self.vertices[hi]
        if local is None:
            raise InputError(f"{self.source}: a matrix animation needs the points it moves")
        pts = np.asarray(local, dtype=np.float64)
        a = pts @ self.matrix_world[lo, :3, :3].T + self.matrix_world[lo, :3, 3]
        if t == 0.0:
            return a
        b = pts @ self.matrix_world[hi, :3, :3].T + self.matrix_world[hi, :3, 3]
        return (1.0 - t) * a + t * b

    def matrix(self, frame: float) -> np.ndarray:
        """The row's matrix at or before ``frame`` (4, 4) — for mapping world points at the
        start into the animation's local space."""
        if self.matrix_world is None:
            raise InputError(f"{self.source}: a vertex animation has no matrix_world")
        lo, hi, t = self._rows(frame)
        if t == 0.0:
            return self.matrix_world[lo].copy()
        return (1.0 - t) * self.matrix_world[lo] + t * self.matrix_world[hi]

    def velocity_frames(self, frame: float) -> tuple[float, float]:
        """The two frames whose positions give the velocity the animation has at ``frame``: the
        frame before and ``frame`` (the motion arriving there), or ``frame`` and the one after
        when nothing comes before; equal frames when the animation has one row."""
        if frame - 1.0 >= self.frames[0]:
            return frame - 1.0, frame
        if frame + 1.0 <= self.frames[-1]:
            return frame, frame + 1.0
        return frame, frame
