"""The ellipsoid graph: what the generator makes and the solver simulates.

A :class:`ParticleGraph` holds the rest state of N oriented particles (ellipsoids) and their
neighbour graph in CSR form. It is saved as one ``.npz`` (no pickle) with exactly these arrays:

===========  ========  ==============================================================
name         shape     meaning
===========  ========  ==============================================================
``x``        (N, 3)    float64 rest centres, metres
``q``        (N, 4)    float64 rest orientations, unit quaternions **(w, x, y, z)**
``radii``    (N, 3)    float64 semi-axes along the columns of rot(q), metres
``m``        (N,)      float64 masses, kg (density × ellipsoid volume; the one particle
                       of a whole solid: density × the mesh's volume)
``nbr_ptr``  (N+1,)    int64 CSR row pointers
``nbr_idx``  (E2,)     int64 neighbour indices: self excluded, sorted per row, symmetric
``body``     (N,)      int64 body (connected component) index, 0..B-1
``meta``     ()        JSON string: settings, version, statistics
``normal``   (N, 3)    optional float64 outward unit surface normal of a particle on a
                       face of the mesh, at rest; zero for the others (edges, corners,
                       interior). Older files without it load with all zeros.
===========  ========  ==============================================================

Loading checks shapes, finiteness, unit quaternions and symmetry, so a damaged or hand-made
file gives a :class:`~opd_core.errors.FileFormatError` instead of a crash later in the solver.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import FileFormatError, InputError

GRAPH_ARRAYS = ("x", "q", "radii", "m", "nbr_ptr", "nbr_idx", "body")


@dataclass(eq=False)
class ParticleGraph:
    """Rest state and neighbour graph of N oriented particles (see module docstring)."""

    x: np.ndarray
    q: np.ndarray
    radii: np.ndarray
    m: np.ndarray
    nbr_ptr: np.ndarray
    nbr_idx: np.ndarray
    body: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)
    normal: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.x = np.ascontiguousarray(self.x, dtype=np.float64)
        self.q = np.ascontiguousarray(self.q, dtype=np.float64)
        self.radii = np.ascontiguousarray(self.radii, dtype=np.float64)
        self.m = np.ascontiguousarray(self.m, dtype=np.float64)
        self.nbr_ptr = np.ascontiguousarray(self.nbr_ptr, dtype=np.int64)
        self.nbr_idx = np.ascontiguousarray(self.nbr_idx, dtype=np.int64)
        self.body = np.ascontiguousarray(self.body, dtype=np.int64)
        self.meta = dict(self.meta)
        if self.normal is None:
            self.normal = np.zeros((self.x.shape[0] if self.x.ndim == 2 else 0, 3))
        self.normal = np.ascontiguousarray(self.normal, dtype=np.float64)
        self.validate(InputError)

    # ------------------------------------------------------------------ checks
    def validate(self, error: type[Exception] = InputError) -> None:
        """Raise ``error`` naming the first broken invariant of the graph."""
        n = self.x.shape[0] if self.x.ndim == 2 else -1
        expect = {
            "x": (n, 3), "q": (n, 4), "radii": (n, 3), "m": (n,),
            "nbr_ptr": (n + 1,), "body": (n,), "normal": (n, 3),
        }
        if n < 1 or self.x.shape != (n, 3):
            raise error(f"particle graph: x has shape {self.x.shape}; expected (N, 3) with N >= 1")
        for name, shape in expect.items():
            arr = getattr(self, name)
            if arr.shape != shape:
                raise error(
                    f"particle graph: {name} has shape {arr.shape}, expected {shape} for "
                    f"N = {n} particles; the file is damaged or was not written by OPD"
                )
        if self.nbr_idx.ndim != 1:
            raise error(f"particle graph: nbr_idx must be 1-D, got shape {self.nbr_idx.shape}")
        for name in ("x", "q", "radii", "m", "normal"):
            arr = getattr(self, name)
            if not np.all(np.isfinite(arr)):
                bad = int(np.argwhere(~np.isfinite(arr))[0][0])
                raise error(f"particle graph: {name} of particle {bad} is not finite")
        if np.any(self.radii <= 0.0):
            bad = int(np.argwhere(self.radii <= 0.0)[0][0])
            raise error(f"particle graph: radii of particle {bad} = {self.radii[bad]} must be > 0")
        if np.any(self.m <= 0.0):
            bad = int(np.argmin(self.m))
            raise error(f"particle graph: mass of particle {bad} = {self.m[bad]} must be > 0")
        nn = np.linalg.norm(self.normal, axis=1)
        if np.any((nn != 0.0) & (np.abs(nn - 1.0) > 1e-6)):
            bad = int(np.argmax((nn != 0.0) * np.abs(nn - 1.0)))
            raise error(f"particle graph: normal of particle {bad} has length {nn[bad]:.9g}; "
                        f"it must be a unit vector or zero (no face)")
        qn = np.linalg.norm(self.q, axis=1)
        if np.any(np.abs(qn - 1.0) > 1e-6):
            bad = int(np.argmax(np.abs(qn - 1.0)))
            raise error(f"particle graph: q of particle {bad} has norm {qn[bad]:.9g}, not 1")
        ptr, idx = self.nbr_ptr, self.nbr_idx
        if ptr[0] != 0 or ptr[-1] != idx.shape[0] or np.any(np.diff(ptr) < 0):
            raise error("particle graph: nbr_ptr is not a valid CSR pointer array")
        if idx.size and (idx.min() < 0 or idx.max() >= n):
            raise error(f"particle graph: nbr_idx has indices outside 0..{n - 1}")
        rows = np.repeat(np.arange(n, dtype=np.int64), np.diff(ptr))
        if np.any(rows == idx):
            bad = int(rows[rows == idx][0])
            raise error(f"particle graph: particle {bad} lists itself as a neighbour")
        if idx.size:
            same_row = rows[1:] == rows[:-1]
            if np.any(same_row & (idx[1:] <= idx[:-1])):
                raise error("particle graph: neighbour lists must be sorted without duplicates")
            fwd = rows * n + idx
            bwd = idx * n + rows
            if not np.array_equal(np.sort(fwd), np.sort(bwd)):
                raise error("particle graph: neighbour lists are not symmetric")
            if np.any(self.body[rows] != self.body[idx]):
                raise error("particle graph: an edge joins particles of two different bodies")
        if self.body.min() < 0:
            raise error("particle graph: body indices must be >= 0")

    # ------------------------------------------------------------------ queries
    @property
    def particle_count(self) -> int:
        return int(self.x.shape[0])

    @property
    def edge_count(self) -> int:
        """Undirected edges (each stored twice in the CSR lists)."""
        return int(self.nbr_idx.shape[0] // 2)

    @property
    def body_count(self) -> int:
        return int(self.body.max()) + 1

    def degrees(self) -> np.ndarray:
        """(N,) int64 neighbour count of each particle."""
        return np.diff(self.nbr_ptr)

    def neighbors(self, i: int) -> np.ndarray:
        return self.nbr_idx[self.nbr_ptr[i] : self.nbr_ptr[i + 1]]

    def edges(self) -> np.ndarray:
        """(E, 2) int64 undirected edges with i < j."""
        rows = np.repeat(np.arange(self.particle_count, dtype=np.int64), self.degrees())
        keep = rows < self.nbr_idx
        return np.stack([rows[keep], self.nbr_idx[keep]], axis=1)

    def rotation_matrices(self) -> np.ndarray:
        """(N, 3, 3) rotation matrices of the rest orientations (columns = ellipsoid axes)."""
        from .quaternion import quat_to_matrix_np

        return quat_to_matrix_np(self.q)

    def subset_body(self, b: int) -> np.ndarray:
        """Indices of the particles of body ``b``."""
        return np.flatnonzero(self.body == b)

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the graph to ``path`` (``.npz``) atomically: a temporary file, then a rename."""
        path = Path(path)
        if path.suffix != ".npz":
            raise InputError(f"graph file {str(path)!r} must end in .npz; rename the output")
        arrays = {name: getattr(self, name) for name in GRAPH_ARRAYS + ("normal",)}
        arrays["meta"] = np.array(json.dumps(self.meta, sort_keys=True))
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp.npz", dir=path.parent)
        os.close(fd)
        try:
            np.savez(tmp, **arrays)
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> "ParticleGraph":
        """Read and check a graph written by :meth:`save`."""
        path = Path(path)
        if not path.is_file():
            raise FileFormatError(f"graph file {str(path)!r} does not exist; check the path")
        try:
            with np.load(path, allow_pickle=False) as data:
                missing = [k for k in GRAPH_ARRAYS + ("meta",) if k not in data.files]
                if missing:
                    raise FileFormatError(
                        f"graph file {str(path)!r} lacks arrays {missing}; it was not written "
                        f"by OPD's ParticleGraph.save"
                    )
                arrays = {k: np.array(data[k]) for k in GRAPH_ARRAYS}
                if "normal" in data.files:
                    arrays["normal"] = np.array(data["normal"])
                meta_raw = data["meta"]
                meta = json.loads(str(meta_raw[()])) if meta_raw.shape == () else None
        except FileFormatError:
            raise
        except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError) as exc:
            raise FileFormatError(
                f"graph file {str(path)!r} cannot be read ({exc}); it is truncated or not an .npz"
            ) from None
        if not isinstance(meta, dict):
            raise FileFormatError(f"graph file {str(path)!r}: meta is not a JSON object")
        for name in ("x", "q", "radii", "m", "normal"):
            if name in arrays and arrays[name].dtype.kind != "f":
                raise FileFormatError(f"graph file {str(path)!r}: {name} is not floating point")
        for name in ("nbr_ptr", "nbr_idx", "body"):
            if arrays[name].dtype.kind not in "iu":
                raise FileFormatError(f"graph file {str(path)!r}: {name} is not integer")
        try:
            return cls(**arrays, meta=meta)
        except InputError as exc:
            raise FileFormatError(f"graph file {str(path)!r}: {exc}") from None

    def summary(self) -> dict[str, Any]:
        """Counts for printing: particles, edges, degree range, bodies."""
        deg = self.degrees()
        return {
            "particles": self.particle_count,
            "edges": self.edge_count,
            "degree_min": int(deg.min()),
            "degree_max": int(deg.max()),
            "degree_mean": float(deg.mean()),
            "bodies": self.body_count,
        }
