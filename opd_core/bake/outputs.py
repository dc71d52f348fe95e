"""The files of a bake as one transaction: opened (or resumed), a frame at a time, checkpointed,
then published together or rolled back.

Output folder::

    OUTDIR/<body>.pc2        vertex positions per frame in the body mesh's own local coordinates
    OUTDIR/particles.npz     x (F, N, 3), q (F, N, 4) per frame; frames, names, object_offsets,
                             radii, body (per particle)
    OUTDIR/bake.json         settings, versions, totals, guard events and per-frame statistics
    OUTDIR/.opd_bake/        work folder while baking (streams and checkpoints); removed at the end

Every output is streamed under a temporary name inside ``.opd_bake/`` and renamed into
``OUTDIR`` only by :meth:`BakeOutputs.publish`, ``bake.json`` last, so a reader never sees half a
bake. :meth:`BakeOutputs.rollback` (a cancel or an error) removes the streams and leaves
``OUTDIR`` as it was; only a committed checkpoint survives, cut back to its frames, for a resume.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import time
import zipfile
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from ..checkpoint import CHECKPOINT_JSON, Checkpoint, save_checkpoint
from ..errors import InputError
from ..filenames import unique_file_names
from ..pc2 import Pc2Writer
from ..skinning import restrict_to_pieces, skin
from ..solver.colliders import build_triangle_grid, keep_points_out, triangle_corners

WORK_DIR = ".opd_bake"
PARTICLES_NPZ = "particles.npz"
BAKE_JSON = "bake.json"
#: The raw streams of the work folder and their names.
_STREAMS = {"x": "x.f64", "q": "q.f64", "frames": "frames.jsonl"}


class _RawStream:
    """Append-only binary file in the work folder (truncated back to a checkpoint on resume)."""

    def __init__(self, path: Path, keep_bytes: int | None = None) -> None:
        self.path = path
        self._f: BinaryIO
        if keep_bytes is None:
            self._f = open(path, "wb")
        else:
            self._f = open(path, "r+b")
            size = os.fstat(self._f.fileno()).st_size
            if size < keep_bytes:
                self._f.close()
                raise InputError(f"bake stream {str(path)!r} is shorter than its checkpoint; bake without --resume")
            self._f.truncate(keep_bytes)
            self._f.seek(keep_bytes)

    def write(self, data: bytes) -> None:
        self._f.write(data)

    def tell(self) -> int:
        self._f.flush()
        return self._f.tell()

    def close(self) -> None:
        if not self._f.closed:
            self._f.flush()
            self._f.close()


class BakeOutputs:
    """The streams of one bake (see the module docstring).

    Parameters
    ----------
    out, work : Path
        The output folder and its work folder (which exists).
    prepared : Prepared
        The bake's bodies, weights and model (:mod:`.prepare`).
    method : str
        Skinning method, "lbs" or "dqs".
    checkpoint : Checkpoint or None
        Resume its streams (cut back to its frames) instead of starting new ones.
    """

    def __init__(self, out: Path, work: Path, prepared, method: str,
                 checkpoint: Checkpoint | None) -> None:
        scene = prepared.scene
        self.out, self.work = out, work
        self.prepared, self.method = prepared, method
        self.names = [b.name for b in scene.bodies]
        self.files = [f + ".pc2" for f in unique_file_names(self.names)]
        self.offsets = np.asarray(prepared.model.object_offsets, dtype=np.int64)
        self.frames_done = 0 if checkpoint is None else checkpoint.frames_done
        self._streams: list[_RawStream] = []
        self.writers: list[Pc2Writer] = []
        for k, body in enumerate(scene.bodies):
            temp = work / f"body-{k}.pc2.part"
            count, start = body.vertices.shape[0], float(scene.frame_start)
            if checkpoint is None:
                self.writers.append(Pc2Writer(out / self.files[k], count, start, 1.0, temp_path=temp))
            else:
                self.writers.append(Pc2Writer.resume(temp, out / self.files[k], count,
                                                     self.frames_done, start, 1.0))
        keep = (lambda key: None) if checkpoint is None else (lambda key: checkpoint.streams[key])
        self._x, self._q, self._stats = (_RawStream(work / _STREAMS[key], keep(key))
                                         for key in ("x", "q", "frames"))
        self._streams = [self._x, self._q, self._stats]
        self._vertices = [np.empty((b.vertices.shape[0], 3)) for b in scene.bodies]
        #: per body: the skinning weights in use (bound to pieces once a body broke)
        self.weights = list(prepared.weights)
        self._rigid = [b.material.rigid for b in scene.bodies]  # lifted as a whole
        # how far a skinned vertex may lie past its particles' ellipsoids (collider push-out)
        self._reach = 2.0 * prepared.model.max_radius
        # the skinned meshes are kept above the ground (skinning.skin_lbs: floors)
        g = scene.ground
        self._floors = (np.zeros((0, 4)) if g is None
                        else np.array([[*g.normal, g.height]], dtype=np.float64))

    def write_frame(self, state, stats: dict[str, Any], started: float) -> float:
        """Skin ``state`` into every body's PC2 and append its particles and ``stats`` (one JSON
        line, with ``skin_write_s`` and ``wall_s`` since ``started``, a ``perf_counter`` time);
        returns the seconds spent skinning and writing."""
        t = time.perf_counter()
        x = np.ascontiguousarray(state.x, dtype=np.float64)
        q = np.ascontiguousarray(state.q, dtype=np.float64)
        prepared, offsets = self.prepared, self.offsets
        frame = prepared.scene.frame_start + self.frames_done
        grid = self._collider_grid(frame)
        for k, writer in enumerate(self.writers):
            a, b = offsets[k], offsets[k + 1]
            to_local = prepared.to_local_at(k, frame)
            if grid is None or self._rigid[k]:
                skin(self.method, self.weights[k], x[a:b], q[a:b], to_local=to_local,
                     out=self._vertices[k], floors=self._floors, whole=self._rigid[k])
            else:
                # a soft body's mesh kept out of the colliders too, in world space
                world = skin(self.method, self.weights[k], x[a:b], q[a:b],
                             floors=self._floors)
                sides = x[a:b][self.weights[k].indices[:, 0]]
                keep_points_out(world, sides, self._reach, grid)
                np.matmul(world, to_local[:3, :3].T, out=self._vertices[k])
                self._vertices[k] += to_local[:3, 3]
            writer.write_frame(self._vertices[k])
        self._x.write(x.tobytes())
        self._q.write(q.tobytes())
        seconds = time.perf_counter() - t
        stats["skin_write_s"] = seconds
        stats["wall_s"] = time.perf_counter() - started
        self._stats.write((json.dumps(jsonable(stats), sort_keys=True) + "\n").encode())
        self.frames_done += 1
        return seconds

    def _collider_grid(self, frame: int):
        """The colliders' triangle grid at scene ``frame`` (None without colliders)."""
        model = self.prepared.model
        if not model.uses_colliders:
            return None
        if not model.uses_moving_colliders:
            return model.collider_grid
        t = (frame - self.prepared.scene.frame_start) / self.prepared.scene.solver.fps
        tris = triangle_corners(model.colliders, [c.vertices if c.motion is None else c.motion(t)
                                                  for c in model.colliders])
        return build_triangle_grid(model.colliders, 0.0, tris=tris,
                                   cell=1.0 / model.collider_grid.inv_cell)

    def follow_pieces(self, model) -> None:
        """Bind every vertex of a body that broke to one of its pieces (the bodies of its graph
        in ``model``, :func:`~opd_core.skinning.restrict_to_pieces`)."""
        for k, graph in enumerate(model.graphs):
            if graph.body_count > self.prepared.graphs[k].body_count:
                self.weights[k] = restrict_to_pieces(self.prepared.weights[k], graph.body)

    def checkpoint(self, fingerprint: str, state, extra: dict[str, Any] | None = None) -> None:
        """Commit a checkpoint: ``state`` after the frames written so far, every stream's
        length (a resume cuts the streams back to it) and ``extra`` (JSON: the fracture)."""
        for w in self.writers:
            w.flush()
        save_checkpoint(self.work, fingerprint, self.frames_done, state,
                        {"x": self._x.tell(), "q": self._q.tell(), "frames": self._stats.tell()},
                        extra)

    def stats_path(self) -> Path:
        return self.work / _STREAMS["frames"]

    def close_streams(self) -> None:
        for s in self._streams:
            s.close()

    def publish_caches(self) -> tuple[dict[str, Path], Path]:
        """Move the caches into the output folder: particles.npz packed from its streams, every
        PC2 renamed over its target; returns (PC2 paths by body name, particles.npz)."""
        self.close_streams()
        work, out, n = self.work, self.out, int(self.offsets[-1])
        graphs = self.prepared.graphs
        done = self.frames_done
        frame_start = self.prepared.scene.frame_start
        particles_tmp = work / (PARTICLES_NPZ + ".part")
        _pack_npz(
            particles_tmp,
            {"frames": np.arange(frame_start, frame_start + done, dtype=np.int64),
             "names": np.array(self.names, dtype=str), "object_offsets": self.offsets,
             "radii": np.concatenate([g.radii for g in graphs]),
             "body": np.concatenate([g.body for g in graphs])},
            {"x": (work / _STREAMS["x"], np.dtype(np.float64), (done, n, 3)),
             "q": (work / _STREAMS["q"], np.dtype(np.float64), (done, n, 4))},
        )
        pc2_paths = {name: w.close() for name, w in zip(self.names, self.writers)}
        os.replace(particles_tmp, out / PARTICLES_NPZ)
        return pc2_paths, out / PARTICLES_NPZ

    def publish_manifest(self, header: dict[str, Any]) -> Path:
        """Write ``bake.json`` (``header`` + the per-frame statistics), the bake's commit, and
        remove the work folder."""
        work = self.work
        _write_bake_json(work / (BAKE_JSON + ".part"), header, self.stats_path())
        os.replace(work / (BAKE_JSON + ".part"), self.out / BAKE_JSON)
        shutil.rmtree(work, ignore_errors=True)
        return self.out / BAKE_JSON

    def rollback(self) -> None:
        """After a cancel or an error: the streams go; a committed checkpoint stays, cut back to
        its frames (no partial frames), for a resume."""
        self.close_streams()
        for w in self.writers:
            w.detach()
        discard_work(self.work)


def discard_work(work: Path) -> None:
    """Remove the work folder, or, if it holds a committed checkpoint, cut its streams back to
    the checkpoint and remove everything that is not part of it."""
    record = work / CHECKPOINT_JSON
    if not record.is_file():
        shutil.rmtree(work, ignore_errors=True)
        return
    data = json.loads(record.read_text())
    for key, name in _STREAMS.items():
        path = work / name
        if path.exists():
            os.truncate(path, data["streams"][key])
    for part in work.glob("body-*.pc2.part"):
        Pc2Writer.truncate(part, int(data["frames_done"]))
    for leftover in (list(work.glob("*.part.tmp")) + list(work.glob("*.tmp"))
                     + [work / (PARTICLES_NPZ + ".part"), work / (BAKE_JSON + ".part")]):
        if leftover.exists():
            leftover.unlink()


def jsonable(obj: Any) -> Any:
    """``obj`` as plain JSON data: dataclasses as dicts, arrays as lists, paths as strings,
    non-finite floats as their names."""
    import dataclasses

    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    if obj is None or isinstance(obj, (bool, int, float, str)):
        if isinstance(obj, float) and not np.isfinite(obj):
            return str(obj)
        return obj
    return repr(obj)


def _npy_header(dtype: np.dtype, shape: tuple[int, ...]) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_2_0(
        buf, {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False, "shape": shape}
    )
    return buf.getvalue()


def _pack_npz(dest: Path, small: dict[str, np.ndarray], raw: dict[str, tuple[Path, np.dtype, tuple[int, ...]]]) -> None:
    """Write an uncompressed .npz from small arrays and raw streams, copying in chunks."""
    with zipfile.ZipFile(dest, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, arr in small.items():
            with zf.open(name + ".npy", "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.ascontiguousarray(arr), allow_pickle=False)
        for name, (path, dtype, shape) in raw.items():
            nbytes = int(np.prod(shape)) * np.dtype(dtype).itemsize
            with zf.open(name + ".npy", "w", force_zip64=True) as f, open(path, "rb") as src:
                f.write(_npy_header(dtype, shape))
                left = nbytes
                while left > 0:
                    chunk = src.read(min(left, 8 << 20))
                    if not chunk:
                        raise OSError(f"stream {path} ended early")
                    f.write(chunk)
                    left -= len(chunk)


def _write_bake_json(dest: Path, header: dict[str, Any], stats_path: Path) -> None:
    """bake.json = header keys + "frames": [...] copied line by line from the stats stream."""
    with open(dest, "w", encoding="utf-8") as f:
        f.write("{\n")
        for key, value in header.items():
            f.write(f" {json.dumps(key)}: {json.dumps(jsonable(value), indent=1, sort_keys=True)},\n")
        f.write(' "frames": [\n')
        first = True
        with open(stats_path, "r", encoding="utf-8") as src:
            for line in src:
                line = line.strip()
                if not line:
                    continue
                f.write(("" if first else ",\n") + "  " + line)
                first = False
        f.write("\n ]\n}\n")
        f.flush()
        os.fsync(f.fileno())


def load_particles(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Read ``particles.npz`` into a dict of arrays (for tests and the add-on)."""
    with np.load(path, allow_pickle=False) as data:
        return {k: np.array(data[k]) for k in data.files}
