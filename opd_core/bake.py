"""The bake driver: scene → graphs → frames → skinned vertex caches on disk.

:func:`bake` generates (or takes) one particle graph per body in world space, builds the solver
model, and runs the frames one by one in Python around the compiled solver step (the umap shape:
progress, cancel and checkpoints come for free between frames). Each frame is skinned and
streamed straight to disk, so memory does not grow with the frame count.

Output folder::

    OUTDIR/<body name>.pc2   vertex positions per frame in the body mesh's own local coordinates
    OUTDIR/particles.npz     x (F, N, 3), q (F, N, 4) per frame; frames, names, object_offsets,
                             radii, body (per particle)
    OUTDIR/bake.json         settings, versions, totals, guard events and per-frame statistics
    OUTDIR/.opd_bake/        work folder while baking (streams and checkpoints); removed at the end

Consistency: every output is streamed under a temporary name inside ``.opd_bake/`` and renamed
into ``OUTDIR`` only when the bake ends, ``bake.json`` last. A cancel (``cancel()`` returning True
is checked before every frame, so it acts within one frame) or an exception removes the streams and
leaves ``OUTDIR`` as it was; only a committed checkpoint survives, for ``resume=True``. When the
stability guard stops the bake, the frames before it are written and :attr:`BakeResult.guard`
holds the error.

Frames: ``scene.frame_start`` is the initial state (skinned, so the first cache frame equals the
input mesh to round-off); every later frame is one ``Simulator.step``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import shutil
import time
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Callable

import numpy as np

from . import __version__
from .checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from .errors import BakeCancelled, InputError, StabilityError
from .graph import ParticleGraph
from .pc2 import Pc2Writer
from .scene import Scene
from .skinning import METHODS, SkinningWeights, skin

WORK_DIR = ".opd_bake"
PARTICLES_NPZ = "particles.npz"
BAKE_JSON = "bake.json"
STAT_FIELDS = ("max_speed", "max_penetration", "shape_residual", "kinetic_energy", "potential_energy")

ProgressFn = Callable[[int, int, float, float], None]


@dataclass
class BakeResult:
    """What :func:`bake` produced.

    Attributes
    ----------
    frames_done : int
        Frames in the caches (the initial frame included).
    frames_requested : int
        ``scene.frame_count``.
    pc2_paths : dict[str, Path]
        Body name → its PC2 file.
    bake_json, particles_npz : Path
    warnings : list[str]
        Generator and bake warnings.
    guard : StabilityError or None
        Set when the stability guard stopped the bake early.
    wall_time : float
        Seconds for the whole call.
    resumed_from : int or None
        Frames taken from a checkpoint.
    """

    frames_done: int
    pc2_paths: dict[str, Path]
    bake_json: Path
    warnings: list[str] = field(default_factory=list)
    guard: StabilityError | None = None
    frames_requested: int = 0
    particles_npz: Path | None = None
    wall_time: float = 0.0
    resumed_from: int | None = None
    out_dir: Path | None = None
    totals: dict[str, Any] = field(default_factory=dict)


# --------------------------------------------------------------------------- streams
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


def _npy_header(dtype: np.dtype, shape: tuple[int, ...]) -> bytes:
    import io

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


def _safe_file_name(name: str) -> str:
    bad = '<>:"/\\|?*\0'
    out = "".join("_" if (c in bad or ord(c) < 32) else c for c in name).strip()
    if out.startswith("."):
        out = "_" + out[1:]
    return out or "body"


def _versions() -> dict[str, str]:
    import numba

    return {
        "opd_core": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "platform": platform.platform(),
    }


def _jsonable(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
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


def _stats_dict(stats: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in STAT_FIELDS:
        value = getattr(stats, name, None)
        out[name] = None if value is None else float(value)
    out["guard_events"] = [str(e) for e in (getattr(stats, "guard_events", None) or [])]
    return out


# --------------------------------------------------------------------------- setup
def _colliders_for_model(scene: Scene) -> list[Any] | None:
    """Colliders for ``Model.build``: the scene's ColliderSpecs moved to world space (the solver
    takes any object with ``vertices``, ``faces`` and the two friction coefficients)."""
    if not scene.colliders:
        return None
    return [dataclasses.replace(c, vertices=c.world_vertices(), matrix_world=np.eye(4)) for c in scene.colliders]


def _graph_for_body(body, work: Path | None, index: int, reuse: bool, log) -> tuple[ParticleGraph, list[str]]:
    """The world-space graph of ``body``: given, cached in the work folder, or generated."""
    cached = work / f"graph-{index}.npz" if work is not None else None
    if body.graph is not None:
        graph = body.graph
    elif reuse and cached is not None and cached.is_file():
        graph = ParticleGraph.load(cached)
    else:
        from .generator import generate_graph

        log(f"generating the particle graph of {body.name!r}")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            graph = generate_graph(body.world_vertices(), body.faces, body.generator)
        if cached is not None:
            graph.save(cached)
    found = [f"{body.name}: {w}" for w in graph.meta.get("warnings", [])]
    return graph, found


def _pins(scene: Scene, weights: list[SkinningWeights]) -> dict[int, np.ndarray] | None:
    pins = {}
    for k, body in enumerate(scene.bodies):
        if body.pin_vertices is not None and body.pin_vertices.size:
            pins[k] = np.unique(weights[k].indices[body.pin_vertices, 0])
    return pins or None


# --------------------------------------------------------------------------- the driver
def bake(
    scene: Scene,
    out_dir: str | os.PathLike[str],
    *,
    progress: ProgressFn | None = None,
    cancel: Callable[[], bool] | None = None,
    checkpoint_every: int = 0,
    resume: bool = False,
    skinning: str | None = None,
    log: Callable[[str], None] | None = None,
) -> BakeResult:
    """Bake ``scene`` into ``out_dir`` (see the module docstring for the files).

    Parameters
    ----------
    scene : Scene
    out_dir : path-like
        Output folder (created if needed). Existing outputs are replaced only when the bake ends.
    progress : callable(frames_done, total, elapsed_s, remaining_s), optional
        Called after every frame.
    cancel : callable() -> bool, optional
        Polled before every frame (and between the set-up phases); True stops the bake and
        raises :class:`BakeCancelled`.
    checkpoint_every : int
        Save the solver state every N frames (0: never) so ``resume=True`` can continue.
    resume : bool
        Continue from the checkpoint in ``out_dir`` if there is one for the same scene (the
        frame count may differ); the result is bit-identical to an uninterrupted bake.
    skinning : "lbs" | "dqs" | None
        Overrides ``scene.skinning.method``.
    log : callable(str), optional
        Receives progress messages for the phases before the frames.

    Raises
    ------
    BakeCancelled
        ``cancel()`` returned True; the output folder is as it was (plus a checkpoint, if any).
    OPDError
        Bad scene or unreadable checkpoint.
    """
    t_start = time.perf_counter()
    log = log or (lambda msg: None)
    from .validate import integer

    if not isinstance(scene, Scene):
        raise InputError(f"bake: scene must be a Scene, got {type(scene).__name__}")
    checkpoint_every = integer("checkpoint_every", checkpoint_every)
    if checkpoint_every < 0:
        raise InputError(f"checkpoint_every = {checkpoint_every} must be >= 0 (0 = no checkpoints)")
    method = skinning or scene.skinning.method
    if method not in METHODS:
        raise InputError(f"skinning = {method!r} is not one of {METHODS}; use 'lbs' or 'dqs'")
    scene = scene.with_overrides(skinning=method)  # part of the checkpoint fingerprint

    from .solver import Model, Simulator, State

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"output folder {str(out)!r} is a file; give a folder")
    out.mkdir(parents=True, exist_ok=True)
    work = out / WORK_DIR
    fingerprint = f"{__version__}:{scene.fingerprint()}"  # a new OPD version starts over
    total = scene.frame_count
    bake_warnings: list[str] = []

    ckpt: Checkpoint | None = None
    if resume:
        ckpt = load_checkpoint(work, fingerprint)
        if ckpt is None:
            bake_warnings.append("no checkpoint to resume from; baked from the first frame")
        elif ckpt.frames_done > total:
            raise InputError(
                f"the checkpoint holds {ckpt.frames_done} frames, more than the {total} asked for; "
                f"ask for at least {ckpt.frames_done} frames or bake without --resume"
            )
    if ckpt is None and work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True, exist_ok=True)

    streams_open: list[Any] = []
    writers: list[Pc2Writer] = []
    done = 0

    def check_cancel(where: str) -> None:
        if cancel is not None and cancel():
            raise BakeCancelled(
                f"bake cancelled {where}; the output folder {str(out)!r} was left as it was"
            )

    try:
        # ---- graphs, model, weights
        t0 = time.perf_counter()
        graphs, materials = [], []
        for k, body in enumerate(scene.bodies):
            graph, found = _graph_for_body(body, work, k, reuse=ckpt is not None, log=log)
            graphs.append(graph)
            materials.append(body.material)
            bake_warnings.extend(found)
            check_cancel("while generating the particle graphs")
        generate_s = time.perf_counter() - t0

        log("computing skinning weights")
        t0 = time.perf_counter()
        sk = scene.skinning
        weights = [
            SkinningWeights.from_graph(body.world_vertices(), graph, influences=sk.influences, falloff=sk.falloff)
            for body, graph in zip(scene.bodies, graphs)
        ]
        to_local = [np.linalg.inv(body.matrix_world) for body in scene.bodies]
        weights_s = time.perf_counter() - t0

        model = Model.build(
            graphs, materials, scene.solver, ground=scene.ground, pins=_pins(scene, weights),
            colliders=_colliders_for_model(scene),
        )
        offsets = np.asarray(getattr(model, "object_offsets"), dtype=np.int64)
        n_particles = int(offsets[-1])
        if ckpt is not None:
            state = State.load(ckpt.state_path)
        else:
            state = State.rest(
                model,
                velocity=np.array([b.velocity for b in scene.bodies], dtype=np.float64),
                angular_velocity=np.array([b.angular_velocity for b in scene.bodies], dtype=np.float64),
            )
        sim = Simulator(model, scene.solver)
        log("compiling the solver")
        compile_s = float(sim.compile() or 0.0)
        check_cancel("before the first frame")

        # ---- streams
        names = [b.name for b in scene.bodies]
        files = [_safe_file_name(n) + ".pc2" for n in names]
        if len({f.lower() for f in files}) != len(files):
            raise InputError("two bodies map to the same output file name; give the bodies distinct names")
        done = 0 if ckpt is None else ckpt.frames_done
        for k, body in enumerate(scene.bodies):
            temp = work / f"body-{k}.pc2.part"
            args = (body.vertices.shape[0], float(scene.frame_start), 1.0)
            if ckpt is None:
                w = Pc2Writer(out / files[k], *args, temp_path=temp)
            else:
                w = Pc2Writer.resume(temp, out / files[k], args[0], done, *args[1:])
            writers.append(w)
        keep = (lambda key: None) if ckpt is None else (lambda key: ckpt.streams[key])
        xs = _RawStream(work / "x.f64", keep("x"))
        qs = _RawStream(work / "q.f64", keep("q"))
        stats_f = _RawStream(work / "frames.jsonl", keep("frames"))
        streams_open = [xs, qs, stats_f]
        vert_buf = [np.empty((b.vertices.shape[0], 3)) for b in scene.bodies]

        def emit(frame_number: int, frame_stats: dict[str, Any], t_begin: float) -> float:
            t = time.perf_counter()
            x = np.ascontiguousarray(state.x, dtype=np.float64)
            q = np.ascontiguousarray(state.q, dtype=np.float64)
            for k in range(len(scene.bodies)):
                a, b = offsets[k], offsets[k + 1]
                skin(method, weights[k], x[a:b], q[a:b], to_local=to_local[k], out=vert_buf[k])
                writers[k].write_frame(vert_buf[k])
            xs.write(x.tobytes())
            qs.write(q.tobytes())
            skin_s = time.perf_counter() - t
            frame_stats["skin_write_s"] = skin_s
            frame_stats["wall_s"] = time.perf_counter() - t_begin
            frame_stats["frame"] = frame_number
            stats_f.write((json.dumps(_jsonable(frame_stats), sort_keys=True) + "\n").encode())
            return skin_s

        def commit_checkpoint() -> None:
            for w in writers:
                w.flush()
            save_checkpoint(
                work, fingerprint, done, state,
                {"x": xs.tell(), "q": qs.tell(), "frames": stats_f.tell()},
            )

        if done == 0:
            zero = {name: 0.0 for name in STAT_FIELDS}
            emit(scene.frame_start, {**zero, "step_s": 0.0, "guard_events": [], "initial": True},
                 time.perf_counter())
            done = 1
            if progress:
                progress(done, total, time.perf_counter() - t_start, 0.0)

        # ---- frames
        guard: StabilityError | None = None
        t_frames = time.perf_counter()
        stepped = 0
        start_done = done
        while done < total:
            check_cancel(f"after {done} of {total} frames")
            frame_number = scene.frame_start + done
            t = time.perf_counter()
            try:
                stats = sim.step(state, frame_number)
            except StabilityError as exc:
                guard = exc
                if getattr(exc, "frame", -1) in (-1, None):
                    exc.frame = frame_number
                break
            step_s = time.perf_counter() - t
            emit(frame_number, {**_stats_dict(stats), "step_s": step_s}, t)
            done += 1
            stepped += 1
            if checkpoint_every and (done - 1) % checkpoint_every == 0 and done < total:
                commit_checkpoint()
            if progress:
                elapsed = time.perf_counter() - t_start
                rate = (time.perf_counter() - t_frames) / max(stepped, 1)
                progress(done, total, elapsed, rate * (total - done))

        # ---- publish
        for s in streams_open:
            s.close()
        t0 = time.perf_counter()
        totals = _totals(work / "frames.jsonl")
        particles_tmp = work / (PARTICLES_NPZ + ".part")
        radii = np.concatenate([g.radii for g in graphs])
        body_ids = np.concatenate([g.body for g in graphs])
        frames_arr = np.arange(scene.frame_start, scene.frame_start + done, dtype=np.int64)
        _pack_npz(
            particles_tmp,
            {"frames": frames_arr, "names": np.array(names, dtype=str), "object_offsets": offsets,
             "radii": radii, "body": body_ids},
            {"x": (work / "x.f64", np.dtype(np.float64), (done, n_particles, 3)),
             "q": (work / "q.f64", np.dtype(np.float64), (done, n_particles, 4))},
        )
        pc2_paths = {}
        for name, w in zip(names, writers):
            pc2_paths[name] = w.close()
        os.replace(particles_tmp, out / PARTICLES_NPZ)
        wall = time.perf_counter() - t_start
        totals.update({
            "frames_done": done, "frames_requested": total, "wall_s": wall, "generate_s": generate_s,
            "skinning_weights_s": weights_s, "compile_s": compile_s,
            "frames_s": time.perf_counter() - t_frames, "particles": n_particles,
            "vertices": int(sum(b.vertices.shape[0] for b in scene.bodies)),
        })
        if done > start_done or ckpt is None:
            totals["frames_per_s"] = stepped / max(time.perf_counter() - t_frames, 1e-12)
        header = {
            "format": "opd-bake-1",
            "status": "complete" if guard is None else "stopped by the stability guard",
            "scene": scene.source or None,
            "fingerprint": fingerprint,
            "versions": _versions(),
            "settings": _settings_json(scene, graphs, method, checkpoint_every),
            "outputs": {"pc2": {n: p.name for n, p in pc2_paths.items()}, "particles": PARTICLES_NPZ},
            "totals": totals,
            "guard": None if guard is None else {
                "message": str(guard), "frame": guard.frame, "body": guard.body, "particle": guard.particle,
            },
            "warnings": bake_warnings,
            "resumed_from": None if ckpt is None else ckpt.frames_done,
        }
        bake_json = out / BAKE_JSON
        _write_bake_json(work / (BAKE_JSON + ".part"), header, work / "frames.jsonl")
        os.replace(work / (BAKE_JSON + ".part"), bake_json)
        shutil.rmtree(work, ignore_errors=True)
        return BakeResult(
            frames_done=done, pc2_paths=pc2_paths, bake_json=bake_json, warnings=bake_warnings,
            guard=guard, frames_requested=total, particles_npz=out / PARTICLES_NPZ, wall_time=wall,
            resumed_from=None if ckpt is None else ckpt.frames_done, out_dir=out, totals=totals,
        )
    except BaseException:
        for s in streams_open:
            s.close()
        for w in writers:
            w.detach()
        # a committed checkpoint survives a cancel or a crash (for resume=True); nothing else does
        keep_work = (work / "checkpoint.json").is_file()
        if keep_work:
            _trim_to_checkpoint(work)
        else:
            shutil.rmtree(work, ignore_errors=True)
        raise


def _trim_to_checkpoint(work: Path) -> None:
    """After a cancel, cut every stream back to the committed checkpoint (no partial frames)."""
    data = json.loads((work / "checkpoint.json").read_text())
    lengths = data["streams"]
    for key, name in (("x", "x.f64"), ("q", "q.f64"), ("frames", "frames.jsonl")):
        path = work / name
        if path.exists():
            os.truncate(path, lengths[key])
    frames = int(data["frames_done"])
    for part in work.glob("body-*.pc2.part"):
        from .pc2 import HEADER, HEADER_SIZE

        with open(part, "rb") as f:
            vcount = HEADER.unpack(f.read(HEADER_SIZE))[2]
        os.truncate(part, HEADER_SIZE + frames * vcount * 12)
    for leftover in list(work.glob("*.part.tmp")) + list(work.glob("*.tmp")) + [work / (PARTICLES_NPZ + ".part"),
                                                                                  work / (BAKE_JSON + ".part")]:
        if leftover.exists():
            leftover.unlink()


def _totals(stats_path: Path) -> dict[str, Any]:
    """Maxima and sums over the per-frame statistics, read back from the stream."""
    out: dict[str, Any] = {"max_speed": 0.0, "max_penetration": 0.0, "max_shape_residual": 0.0,
                           "step_s": 0.0, "skin_write_s": 0.0, "guard_events": 0}
    with open(stats_path, "rb") as f:
        for line in f:
            rec = json.loads(line)
            for key, name in (("max_speed", "max_speed"), ("max_penetration", "max_penetration"),
                              ("max_shape_residual", "shape_residual")):
                v = rec.get(name)
                if isinstance(v, (int, float)):
                    out[key] = max(out[key], float(v))
            out["step_s"] += float(rec.get("step_s") or 0.0)
            out["skin_write_s"] += float(rec.get("skin_write_s") or 0.0)
            out["guard_events"] += len(rec.get("guard_events") or [])
    return out


def _settings_json(scene: Scene, graphs: list[ParticleGraph], method: str, checkpoint_every: int) -> dict[str, Any]:
    bodies = []
    for body, graph in zip(scene.bodies, graphs):
        bodies.append({
            "name": body.name,
            "vertices": int(body.vertices.shape[0]),
            "faces": int(body.faces.shape[0]),
            "particles": graph.particle_count,
            "graph": graph.summary(),
            "matrix_world": body.matrix_world.tolist(),
            "velocity": list(body.velocity),
            "angular_velocity": list(body.angular_velocity),
            "material": _jsonable(body.material),
            "generator": _jsonable(body.generator),
            "pinned_vertices": 0 if body.pin_vertices is None else int(body.pin_vertices.size),
            "source": body.source,
        })
    return {
        "solver": _jsonable(scene.solver),
        "ground": _jsonable(scene.ground),
        "frame_start": scene.frame_start,
        "frame_end": scene.frame_end,
        "skinning": {**_jsonable(scene.skinning), "method": method},
        "checkpoint_every": checkpoint_every,
        "bodies": bodies,
        "colliders": [
            {"name": c.name, "vertices": int(c.vertices.shape[0]), "faces": int(c.faces.shape[0]),
             "static_friction": c.static_friction, "dynamic_friction": c.dynamic_friction}
            for c in scene.colliders
        ],
    }


def _write_bake_json(dest: Path, header: dict[str, Any], stats_path: Path) -> None:
    """bake.json = header keys + "frames": [...] copied line by line from the stats stream."""
    with open(dest, "w", encoding="utf-8") as f:
        f.write("{\n")
        for key, value in header.items():
            f.write(f" {json.dumps(key)}: {json.dumps(_jsonable(value), indent=1, sort_keys=True)},\n")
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
