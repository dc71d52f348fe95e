"""The particles of an object, kept in the .blend so that a bake simulates the ones Generate made.

Generate (and a bake that had to generate) stores the object's world-space
:class:`~opd_core.graph.ParticleGraph` in ``obj.opd["graph"]`` (ID properties: double and int
arrays plus a JSON ``meta``) together with :func:`particle_key`, a hash of everything that shapes
the particles: the mesh's local vertices and triangles, ``matrix_world``, the generator
settings and the core's version. A bake whose key matches simulates the stored graph instead of
generating again.

Why in the .blend and not only in memory: a saved file bakes later (after a reload, or headless
on a render farm with ``opd_bake.py``) with the very particles the artist looked at, without
regenerating (4.5 s for Suzanne, minutes for large meshes). The cost is about 100 bytes per
particle (Suzanne's 1495: 0.2 MB). Undo keeps it consistent for free: the graph is object data.

The pure part (:func:`particle_key`, :func:`graph_to_arrays`) needs only numpy, and only the
functions that read or write arrays import it: the panel calls :func:`looks_current` while
drawing, before numpy may be importable.
"""

from __future__ import annotations

import hashlib
import json
from typing import TYPE_CHECKING, Any

from . import env

if TYPE_CHECKING:
    import numpy as np

#: Key of the ID property group that holds the graph, on ``obj.opd``.
STORE = "graph"
#: Bump when the stored layout changes (older stores are then ignored, never misread).
STORE_VERSION = 1
_FLOATS = ("x", "q", "radii", "m", "normal")
_INTS = ("nbr_ptr", "nbr_idx", "body")
_WIDTH = {"x": 3, "q": 4, "radii": 3, "normal": 3}


# ------------------------------------------------------------------ pure helpers (no Blender)
def particle_key(vertices: np.ndarray, faces: np.ndarray, matrix_world: np.ndarray,
                 settings: dict[str, Any], version: str) -> str:
    """Hex digest of everything that shapes an object's particles.

    Parameters
    ----------
    vertices : (V, 3) float64
        Local rest positions, as the bake reads them.
    faces : (F, 3) int64
        Triangles.
    matrix_world : (4, 4) float64
    settings : dict
        ``GeneratorSettings.to_dict()``.
    version : str
        The core's version: a new generator may place particles differently.
    """
    import numpy as np

    h = hashlib.sha256(b"opd-particles-1\0")
    h.update(version.encode() + b"\0")
    h.update(json.dumps(settings, sort_keys=True, default=repr).encode() + b"\0")
    for arr, dtype in ((vertices, np.float64), (faces, np.int64), (matrix_world, np.float64)):
        a = np.ascontiguousarray(arr, dtype=dtype)
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def graph_to_arrays(graph: Any) -> dict[str, Any]:
    """The ID-property form of a graph: flat float64 / int32 arrays and the meta as JSON."""
    import numpy as np

    out: dict[str, Any] = {name: np.ascontiguousarray(getattr(graph, name), dtype=np.float64).ravel()
                           for name in _FLOATS}
    for name in _INTS:
        arr = np.asarray(getattr(graph, name))
        if arr.size and (arr.min() < 0 or arr.max() >= 2**31):
            raise env.light_core_module("errors").InputError(
                f"particle graph: {name} holds values outside 0..2^31 ({arr.min()}..{arr.max()}); "
                f"it cannot be stored in the .blend, use fewer particles"
            )
        out[name] = np.ascontiguousarray(arr, dtype=np.int32)
    out["meta"] = json.dumps(graph.meta, sort_keys=True)
    return out


def arrays_to_graph(arrays: dict[str, Any]) -> Any:
    """Inverse of :func:`graph_to_arrays` (the graph checks itself on construction)."""
    import numpy as np

    graph_cls = env.core_module("graph").ParticleGraph
    kw: dict[str, Any] = {}
    for name in _FLOATS:
        a = np.array(arrays[name], dtype=np.float64)
        kw[name] = a.reshape(-1, _WIDTH[name]) if name in _WIDTH else a
    for name in _INTS:
        kw[name] = np.array(arrays[name], dtype=np.int64)
    return graph_cls(**kw, meta=json.loads(arrays["meta"]))


# ------------------------------------------------------------------ on the object
def _group(obj: Any) -> Any:
    store = obj.opd.get(STORE)
    if store is None or store.get("version") != STORE_VERSION:
        return None
    return store


def stored_key(obj: Any) -> str:
    """The key of the stored particles, or "" when there are none."""
    store = _group(obj)
    return "" if store is None else str(store.get("key", ""))


def stored_graph(obj: Any, key: str) -> Any:
    """The stored graph if it was made from exactly what ``key`` hashes, else None."""
    store = _group(obj)
    if store is None or store.get("key") != key:
        return None
    return arrays_to_graph({name: store[name] for name in _FLOATS + _INTS + ("meta",)})


def any_stored_graph(obj: Any) -> Any:
    """The stored graph whatever made it (for the preview), or None."""
    store = _group(obj)
    return None if store is None else stored_graph(obj, store.get("key"))


def store_graph(obj: Any, graph: Any, key: str, inputs: dict[str, Any]) -> None:
    """Keep ``graph`` with ``obj``; ``inputs`` are the property values it was made from (the
    panel compares them to tell the artist when a bake will generate again)."""
    import numpy as np

    arrays = graph_to_arrays(graph)
    obj.opd[STORE] = {"version": STORE_VERSION, "key": key, "inputs": json.dumps(inputs, sort_keys=True),
                      **arrays}
    stats = graph.meta.get("stats", {})
    obj.opd.particle_count = int(graph.particle_count)
    obj.opd.particle_bodies = int(graph.body_count)
    obj.opd.particle_mass = float(stats.get("total_mass", float(np.sum(graph.m))))
    obj.opd.generate_seconds = float(stats.get("seconds", 0.0))


def clear(obj: Any) -> None:
    """Forget the stored particles."""
    if STORE in obj.opd:
        del obj.opd[STORE]
    obj.opd.particle_count = 0
    obj.opd.particle_bodies = 0
    obj.opd.particle_mass = 0.0


def panel_inputs(obj: Any) -> dict[str, Any]:
    """What the panel can read cheaply (no mesh hashing in a draw): the generator properties,
    the matrix and the mesh's counts. Equal inputs do not prove the key equal (a vertex may have
    moved), so the panel words it as a hint and the bake decides by the key."""
    o = obj.opd
    mesh = obj.data
    return {
        "density": round(float(o.density), 6), "max_radius": round(float(o.max_radius), 9),
        "num_candidate_centers": int(o.num_candidate_centers),
        "max_distance_neighbors": round(float(o.max_distance_neighbors), 9),
        "max_num_neighbors": int(o.max_num_neighbors),
        "matrix": [round(float(v), 7) for row in obj.matrix_world for v in row],
        "vertices": len(mesh.vertices), "polygons": len(mesh.polygons),
    }


def looks_current(obj: Any) -> bool:
    """True when stored particles exist and the panel's cheap inputs still match them."""
    store = _group(obj)
    if store is None:
        return False
    try:
        return bool(json.loads(store.get("inputs", "{}")) == panel_inputs(obj))
    except (TypeError, ValueError):  # a hand-edited property: treat as changed
        return False
