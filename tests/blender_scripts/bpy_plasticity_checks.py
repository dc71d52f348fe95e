"""Plasticity (issue 18) through the add-on in the ``bpy`` module.

Run by bpy_addon_checks.py after its own checks (the installed extension), or alone on the
add-on of this checkout, for development:

    python tests/blender_scripts/bpy_plasticity_checks.py WORKDIR [NAME ...]

Each check starts from an empty file with a small ball and few particles. The last stdout line is
``OPD-RESULT <json>`` when run alone.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import os
import time
from typing import Any, Callable

#: numpy, imported by :func:`run` once the add-on made it importable
np: Any = None
FPS = 24

#: name → function, in the order they run
CHECKS: dict[str, Callable[[], Any]] = {}
CTX: dict[str, Any] = {}


def check(name: str) -> Callable[[Callable[[], Any]], Callable[[], Any]]:
    def register(fn: Callable[[], Any]) -> Callable[[], Any]:
        CHECKS[name] = fn
        return fn
    return register


def fresh(frame_start: int, frame_end: int) -> Any:
    """An empty file with the scene's range, fps, gravity, the ground at 0 and shape keys."""
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    scene.frame_start, scene.frame_end = frame_start, frame_end
    scene.frame_set(frame_start)
    s = scene.opd
    s.gravity, s.use_ground, s.ground_height = (0.0, 0.0, -9.81), True, 0.0
    s.substeps, s.iterations, s.output = 8, 1, "SHAPE_KEYS"
    return scene


def ball(name: str, location: tuple[float, float, float]) -> Any:
    """A 10 cm soft ball thrown down at 5 m/s (40 particles)."""
    import bpy

    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2, radius=0.1, location=location)
    obj = bpy.context.object
    obj.name = name
    o = obj.opd
    o.role, o.num_candidate_centers = "SOFT_BODY", 40
    o.self_collision, o.damping = False, 0.1
    o.inherit_velocity, o.initial_velocity = False, (0.0, 0.0, -5.0)
    return obj


def height(obj: Any, frame: int) -> float:
    """Height (m) of ``obj``'s evaluated mesh at ``frame``: what Blender shows."""
    import bpy

    bpy.context.scene.frame_set(frame)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = ev.to_mesh()
    z = np.array([(ev.matrix_world @ v.co).z for v in mesh.vertices])
    ev.to_mesh_clear()
    return float(np.ptp(z))


# ------------------------------------------------------------------ the checks
@check("plasticity_properties_reach_the_core")
def _properties() -> str:
    """obj.opd.plastic_* default to the core Material's fields, reach it through scene_build,
    and a plastic_max below the yield is an error naming the key and the object."""
    import bpy

    solver = CTX["env"].core_module("solver")
    defaults = {f.name: f.default for f in dataclasses.fields(solver.Material)}
    fresh(1, 2)
    obj = ball("Clay", (0.0, 0.0, 0.5))
    o = obj.opd
    for key in ("plastic_yield", "plastic_creep", "plastic_max"):
        assert math.isclose(getattr(o, key), defaults[key], rel_tol=1e-6, abs_tol=1e-9), (key, getattr(o, key))
    o.plastic_yield, o.plastic_creep, o.plastic_max = 0.03, 0.25, 0.4
    mat = CTX["scene_build"].material(obj)
    got = (mat.plastic_yield, mat.plastic_creep, mat.plastic_max)
    assert all(math.isclose(g, w, rel_tol=1e-6) for g, w in zip(got, (0.03, 0.25, 0.4))), got
    assert mat.plastic
    o.plastic_max = 0.01
    try:  # the operator reports the error (bpy raises it as a RuntimeError) and bakes nothing
        status = bpy.ops.opd.bake(objects="Clay")
        raise AssertionError(f"the bake ran: {status}")
    except RuntimeError as exc:
        assert "plastic_max" in str(exc) and "Clay" in str(exc), exc
    assert obj.opd.baked_frames == 0
    try:
        CTX["scene_build"].body_spec(obj)
        raise AssertionError("plastic_max below plastic_yield was accepted")
    except CTX["env"].core_module("errors").InputError as exc:
        message = str(exc)
    assert "plastic_max" in message and "plastic_yield" in message, message
    return message


@check("clay_ball_bake_stays_flattened")
def _clay() -> str:
    """An elastic and a clay ball thrown onto the ground, baked with the operator: the clay
    ball's mesh (what Blender shows) stays flattened, the elastic one springs back."""
    scene = fresh(1, 14)
    elastic = ball("Elastic", (-0.3, 0.0, 0.3))
    clay = ball("Clay", (0.3, 0.0, 0.3))
    clay.opd.plastic_yield, clay.opd.plastic_creep, clay.opd.plastic_max = 0.02, 0.5, 0.5
    rest = {o.name: height(o, 1) for o in (elastic, clay)}
    import bpy

    t = time.perf_counter()
    status = bpy.ops.opd.bake(objects="Elastic,Clay")
    assert status == {"FINISHED"}, status
    seconds = time.perf_counter() - t
    last = scene.frame_end
    ratio = {o.name: height(o, last) / rest[o.name] for o in (elastic, clay)}
    assert ratio["Clay"] < 0.85, ratio
    assert ratio["Elastic"] > ratio["Clay"] + 0.1, ratio
    return f"mesh height / rest at frame {last}: {ratio} (bake {seconds:.1f} s)"


def run(record: Callable[[str], Callable[[Callable[[], Any]], None]], results: dict[str, Any], package: str,
        work: str, only: list[str] | None = None) -> None:
    """Run the checks (``only`` some) with ``record`` (bpy_addon_checks.check) on the add-on
    ``package``."""
    CTX["env"] = importlib.import_module(f"{package}.env")
    CTX["env"].ensure_dependencies()
    global np
    np = importlib.import_module("numpy")
    CTX["scene_build"] = importlib.import_module(f"{package}.scene_build")
    CTX["work"] = work
    os.makedirs(work, exist_ok=True)
    for name, fn in CHECKS.items():
        if only and name not in only:
            continue
        t = time.perf_counter()
        record(name)(fn)
        results["timings"][f"plasticity:{name}"] = time.perf_counter() - t


def main() -> None:
    """Alone, or in Blender 3.4: see :mod:`check_runner`."""
    import sys

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # (Blender does not add it)
    import check_runner

    check_runner.main(run)


if __name__ == "__main__":
    main()
