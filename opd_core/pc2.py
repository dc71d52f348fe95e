"""PC2 point caches: the vertex-animation format Blender's Mesh Cache modifier reads.

Layout (all little-endian)::

    offset  size  field
    0       12    signature   b"POINTCACHE2\\0"
    12      4     int32       file version, always 1
    16      4     int32       vertex count V
    20      4     float32     start frame
    24      4     float32     sample rate (frames between two samples; 1.0 = every frame)
    28      4     int32       sample (frame) count F
    32      F·V·12            float32 x, y, z of every vertex, frame after frame

Positions are in the mesh's own (object-local) coordinates, as the Mesh Cache modifier expects.

:class:`Pc2Writer` streams frames to a temporary name in the target folder and renames it over
the target only when it is closed, so a reader never sees a half-written cache and an aborted
write leaves the previous file untouched. A writer can also re-open its own temporary file to
continue a bake from a checkpoint (:meth:`Pc2Writer.resume`).
"""

from __future__ import annotations

import os
import struct
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

from .errors import FileFormatError, InputError

SIGNATURE = b"POINTCACHE2\0"
VERSION = 1
#: struct layout of the 32-byte header
HEADER = struct.Struct("<12siiffi")
HEADER_SIZE = HEADER.size
_FRAME_COUNT_OFFSET = 28
_F32 = np.dtype("<f4")


@dataclass(frozen=True, eq=False)
class Pc2:
    """A point cache read into memory.

    Attributes
    ----------
    positions : ndarray, (F, V, 3) float32
        Vertex positions per frame, in the mesh's local coordinates.
    start_frame : float
        Scene frame of the first sample.
    sample_rate : float
        Frames between two samples.
    """

    positions: np.ndarray
    start_frame: float = 1.0
    sample_rate: float = 1.0

    @property
    def frame_count(self) -> int:
        return int(self.positions.shape[0])

    @property
    def vertex_count(self) -> int:
        return int(self.positions.shape[1])


def _check_frame_args(vertex_count: int, start_frame: float, sample_rate: float, path: Path) -> None:
    if isinstance(vertex_count, bool) or int(vertex_count) != vertex_count or vertex_count < 1:
        raise InputError(f"PC2 {str(path)!r}: vertex count {vertex_count!r} must be a whole number >= 1")
    if vertex_count > 2**31 - 1:
        raise InputError(f"PC2 {str(path)!r}: {vertex_count} vertices do not fit the int32 header")
    if not np.isfinite(start_frame):
        raise InputError(f"PC2 {str(path)!r}: start frame {start_frame!r} must be finite")
    if not (np.isfinite(sample_rate) and sample_rate > 0):
        raise InputError(f"PC2 {str(path)!r}: sample rate {sample_rate!r} must be > 0")


class Pc2Writer:
    """Write a PC2 file frame by frame; the file appears under ``path`` only on :meth:`close`.

    Parameters
    ----------
    path : path-like
        Final file name.
    vertex_count : int
        Vertices per frame.
    start_frame, sample_rate : float
        Header fields (see module docstring).
    temp_path : path-like, optional
        Where to stream the frames; by default a fresh hidden name next to ``path``. Must be on
        the same file system as ``path`` (the final step is an ``os.replace``).

    Use as a context manager: an exception inside the ``with`` block aborts the write and
    removes the temporary file.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        vertex_count: int,
        start_frame: float = 1.0,
        sample_rate: float = 1.0,
        *,
        temp_path: str | os.PathLike[str] | None = None,
        _resume_frames: int | None = None,
    ) -> None:
        self.path = Path(path)
        _check_frame_args(vertex_count, start_frame, sample_rate, self.path)
        self.vertex_count = int(vertex_count)
        self.start_frame = float(start_frame)
        self.sample_rate = float(sample_rate)
        self._frame_bytes = self.vertex_count * 12
        if temp_path is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix="." + self.path.name + ".", suffix=".tmp", dir=self.path.parent)
            os.close(fd)
            self.temp_path = Path(tmp)
        else:
            self.temp_path = Path(temp_path)
            self.temp_path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO
        if _resume_frames is None:
            self._file = open(self.temp_path, "wb")
            self.frame_count = 0
            self._file.write(self._header(0))
        else:
            self._file = open(self.temp_path, "r+b")
            size = os.fstat(self._file.fileno()).st_size
            keep = HEADER_SIZE + _resume_frames * self._frame_bytes
            if size < keep:
                self._file.close()
                raise FileFormatError(
                    f"partial PC2 {str(self.temp_path)!r} holds {(size - HEADER_SIZE) // self._frame_bytes} "
                    f"frames, fewer than the {_resume_frames} the checkpoint needs; bake again without resume"
                )
            self._file.truncate(keep)
            self._file.seek(keep)
            self.frame_count = int(_resume_frames)
        self.closed = False

    @classmethod
    def resume(
        cls,
        temp_path: str | os.PathLike[str],
        path: str | os.PathLike[str],
        vertex_count: int,
        frames: int,
        start_frame: float = 1.0,
        sample_rate: float = 1.0,
    ) -> "Pc2Writer":
        """Re-open a partial stream, keep its first ``frames`` frames and append after them."""
        return cls(path, vertex_count, start_frame, sample_rate, temp_path=temp_path, _resume_frames=frames)

    @staticmethod
    def truncate(temp_path: str | os.PathLike[str], frames: int) -> None:
        """Cut a partial stream (the temporary file of a writer that was not closed) back to its
        first ``frames`` frames, for a later :meth:`resume`."""
        with open(temp_path, "rb") as f:
            vertex_count = HEADER.unpack(f.read(HEADER_SIZE))[2]
        os.truncate(temp_path, HEADER_SIZE + int(frames) * vertex_count * 12)

    def _header(self, frames: int) -> bytes:
        return HEADER.pack(SIGNATURE, VERSION, self.vertex_count, self.start_frame, self.sample_rate, frames)

    def write_frame(self, positions: np.ndarray) -> None:
        """Append one frame of (V, 3) positions (converted to little-endian float32)."""
        if self.closed:
            raise ValueError("PC2 writer is closed")
        arr = np.asarray(positions)
        if arr.shape != (self.vertex_count, 3):
            raise InputError(
                f"PC2 {str(self.path)!r}: frame has shape {arr.shape}, expected ({self.vertex_count}, 3)"
            )
        self._file.write(np.ascontiguousarray(arr, dtype=_F32).tobytes())
        self.frame_count += 1

    def flush(self) -> int:
        """Flush to the OS and return the number of frames in the temporary file."""
        self._file.flush()
        return self.frame_count

    def close(self) -> Path:
        """Write the final frame count into the header and rename the file to ``path``."""
        if self.closed:
            return self.path
        self._file.seek(0)
        self._file.write(self._header(self.frame_count))
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        self.closed = True
        self.path.parent.mkdir(parents=True, exist_ok=True)
        os.replace(self.temp_path, self.path)
        return self.path

    def detach(self) -> None:
        """Close the temporary file without publishing it (kept for a later :meth:`resume`)."""
        if not self.closed:
            self._file.flush()
            self._file.close()
            self.closed = True

    def abort(self) -> None:
        """Close and delete the temporary file; ``path`` is left as it was."""
        self.detach()
        try:
            os.unlink(self.temp_path)
        except FileNotFoundError:
            pass

    def __enter__(self) -> "Pc2Writer":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def write_pc2(
    path: str | os.PathLike[str],
    positions: np.ndarray,
    start_frame: float = 1.0,
    sample_rate: float = 1.0,
) -> Path:
    """Write (F, V, 3) positions to a PC2 file atomically."""
    arr = np.asarray(positions)
    if arr.ndim != 3 or arr.shape[2] != 3 or arr.shape[1] < 1:
        raise InputError(f"PC2 {str(path)!r}: positions have shape {arr.shape}, expected (F, V, 3)")
    with Pc2Writer(path, arr.shape[1], start_frame, sample_rate) as writer:
        for frame in arr:
            writer.write_frame(frame)
    return Path(path)


def read_pc2_header(path: str | os.PathLike[str]) -> tuple[int, float, float, int]:
    """Return (vertex_count, start_frame, sample_rate, frame_count) after checking the file size."""
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"PC2 file {str(path)!r} does not exist; check the path")
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(HEADER_SIZE)
    if len(head) < HEADER_SIZE:
        raise FileFormatError(
            f"PC2 file {str(path)!r} is {size} bytes, shorter than the {HEADER_SIZE}-byte header; "
            f"it is truncated or not a PC2 file"
        )
    sig, version, vcount, start, rate, fcount = HEADER.unpack(head)
    if sig != SIGNATURE:
        raise FileFormatError(f"PC2 file {str(path)!r} does not start with {SIGNATURE!r}; it is not a PC2 file")
    if version != VERSION:
        raise FileFormatError(f"PC2 file {str(path)!r} has version {version}; only version 1 is defined")
    if vcount < 1 or fcount < 0:
        raise FileFormatError(
            f"PC2 file {str(path)!r} has {vcount} vertices and {fcount} frames in its header; it is damaged"
        )
    expected = HEADER_SIZE + fcount * vcount * 12
    if size != expected:
        raise FileFormatError(
            f"PC2 file {str(path)!r} is {size} bytes but its header ({vcount} vertices × {fcount} frames) "
            f"needs {expected}; it is truncated or damaged"
        )
    return int(vcount), float(start), float(rate), int(fcount)


def read_pc2(path: str | os.PathLike[str], mmap: bool = False) -> Pc2:
    """Read a PC2 file; ``mmap=True`` maps the positions read-only instead of loading them."""
    vcount, start, rate, fcount = read_pc2_header(path)
    shape = (fcount, vcount, 3)
    pos: np.ndarray
    if mmap and fcount > 0:
        pos = np.memmap(path, dtype=_F32, mode="r", offset=HEADER_SIZE, shape=shape)
    else:
        with open(path, "rb") as f:
            f.seek(HEADER_SIZE)
            pos = np.fromfile(f, dtype=_F32, count=fcount * vcount * 3).reshape(shape)
    return Pc2(positions=pos, start_frame=start, sample_rate=rate)


def read_pc2_frame(path: str | os.PathLike[str], index: int) -> np.ndarray:
    """Read one frame (0-based sample index) as a (V, 3) float32 array without loading the rest."""
    vcount, _, _, fcount = read_pc2_header(path)
    if not 0 <= index < fcount:
        raise InputError(f"PC2 file {str(path)!r} has {fcount} frames; sample {index} does not exist")
    with open(path, "rb") as f:
        f.seek(HEADER_SIZE + index * vcount * 12)
        return np.fromfile(f, dtype=_F32, count=vcount * 3).reshape(vcount, 3)
