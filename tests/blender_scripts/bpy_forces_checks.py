"""Blender's Wind and Force fields acting on OPD bodies (issue 18), through the add-on in ``bpy``.

Run by bpy_addon_checks.py after its own checks (the installed extension), or alone on the
add-on of this checkout, for development::

    python tests/blender_scripts/bpy_forces_checks.py WORKDIR [NAME ...]

Each check starts from an empty file with a small ball, few particles and a short frame range.
The last stdout line is ``OPD-RESULT <json>`` when run alone.
"""

from __future__ import annotations

import importlib
import math
import os
import time
from typing import Any, Callable

#: numpy, imported by :func:`run` once the add-on made it importable
np: Any = None
FPS = 24

CHECKS: dict[str, Callable[[], Any]] = {}
CTX: dict[str, Any] = {}


def check(name: str) -> Callable[[Callable[[], Any]], Callable[[], Any]]:
    def register(fn: Callable[[], Any]) -> Callable[[], Any]:
        CHECKS[name] = fn
        return fn
    return register


def bpy_() -> Any:
    import bpy

    return bpy


def fresh(frame_end: int) -> Any:
    """An empty file: frames 1..frame_end at 24 fps, no gravity, no ground."""
    bpy = bpy_()
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = FPS, 1.0
    scene.frame_start, scene.frame_end = 1, frame_end
    scene.frame_set(1)
    s = scene.opd
    s.gravity, s.use_ground, s.substeps, s.iterations, s.output = (0.0, 0.0, 0.0), False, 4, 1, "SHAPE_KEYS"
    return scene


def ball(name: str, location: tuple[float, float, float]) -> Any:
    bpy = bpy_()
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2, radius=0.1, location=location)
    obj = bpy.context.object
    obj.name = name
    obj.opd.role = "SOFT_BODY"
    obj.opd.num_candidate_centers = 40
    return obj


def field(kind: str, name: str, location: tuple[float, float, float],
          rotation: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Any:
    bpy = bpy_()
    bpy.ops.object.effector_add(type=kind, location=location, rotation=rotation)
    obj = bpy.context.object
    obj.name = name
    return obj


def centre(obj: Any, frame: int) -> Any:
    """Mean world vertex of ``obj``'s evaluated mesh at ``frame`` (what Blender shows)."""
    bpy = bpy_()
    bpy.context.scene.frame_set(frame)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = ev.to_mesh()
    local = np.array([v.co[:] for v in mesh.vertices], dtype=np.float64)
    m = np.array(ev.matrix_world)
    ev.to_mesh_clear()
    return (local @ m[:3, :3].T + m[:3, 3]).mean(axis=0)


# ------------------------------------------------------------------ the checks
@check("force_fields_reach_the_core")
def _reach() -> str:
    """A Wind turned to blow along +x and a Force field become the core's ForceFields: kind,
    strength, the z axis as direction, Flow as drag, noise, seed and the falloff settings; a
    field disabled in viewports is left out; the panel lists them."""
    scene = fresh(4)
    ball("Ball", (0.0, 0.0, 0.5))
    wind = field("WIND", "Breeze", (0.0, 0.0, 0.0), rotation=(0.0, math.pi / 2, 0.0))
    f = wind.field
    f.strength, f.flow, f.noise, f.seed = 3.0, 2.0, 0.5, 7
    f.falloff_type, f.falloff_power, f.use_max_distance, f.distance_max = "TUBE", 1.5, True, 4.0
    f.use_radial_max, f.radial_max, f.radial_falloff = True, 2.0, 1.0
    sink = field("FORCE", "Sink", (1.0, 2.0, 3.0))
    sink.field.strength = -2.0
    off = field("FORCE", "Off", (0.0, 0.0, 0.0))
    off.hide_viewport = True
    forces = {ff.name: ff for ff in CTX["scene_build"].force_fields(scene)}
    assert sorted(forces) == ["Breeze", "Sink"], sorted(forces)
    b, s = forces["Breeze"], forces["Sink"]
    assert b.kind == "wind" and abs(b.strength - 3.0) < 1e-6 and abs(b.drag - 2.0) < 1e-6
    assert np.allclose(b.direction, (1.0, 0.0, 0.0), atol=1e-6), b.direction
    assert abs(b.noise - 0.5) < 1e-6 and b.seed == 7 and b.falloff == "tube"
    assert abs(b.falloff_power - 1.5) < 1e-6 and abs(b.max_distance - 4.0) < 1e-6
    assert abs(b.radial_max - 2.0) < 1e-6 and abs(b.radial_power - 1.0) < 1e-6
    assert s.kind == "point" and abs(s.strength + 2.0) < 1e-6 and s.drag == 0.0
    assert np.allclose(s.location, (1.0, 2.0, 3.0)) and s.max_distance == 0.0
    core = CTX["scene_build"].build_scene(scene, [scene.objects["Ball"]], [])
    assert sorted(ff.name for ff in core.forces) == ["Breeze", "Sink"], core.forces
    return f"{len(core.forces)} fields: " + ", ".join(f"{ff.name} ({ff.kind})" for ff in core.forces)


@check("wind_blows_a_ball_at_its_terminal_speed")
def _terminal() -> str:
    """A Wind of strength 4 and Flow 4 blowing along +x: the baked ball (what Blender shows)
    drifts over the last frame at the mean speed v_t(1 − e^(−k t)) averages to there, v_t =
    strength / flow = 1 m/s, within 5 %."""
    fresh(12)
    obj = ball("Blown", (0.0, 0.0, 0.5))
    wind = field("WIND", "Gale", (0.0, 0.0, 0.0), rotation=(0.0, math.pi / 2, 0.0))
    wind.field.strength, wind.field.flow = 4.0, 4.0
    status = bpy_().ops.opd.bake(objects=obj.name)
    assert status == {"FINISHED"}, status
    drift = (centre(obj, 12) - centre(obj, 11)) * FPS
    k, t0, t1 = 4.0, 10 / FPS, 11 / FPS
    want = 1.0 * (1.0 + (math.exp(-k * t1) - math.exp(-k * t0)) / (k * (t1 - t0)))
    assert abs(drift[0] / want - 1.0) < 0.05, (drift, want)
    assert abs(drift[1]) < 1e-3 and abs(drift[2]) < 1e-3, drift
    return f"drift {drift[0]:.4f} m/s against {want:.4f} m/s"


def run(record: Callable[[str], Callable[[Callable[[], Any]], None]], results: dict[str, Any], package: str,
        work: str, only: list[str] | None = None) -> None:
    """Run the checks (``only`` some) with ``record`` (bpy_addon_checks.check) on the add-on
    ``package``."""
    CTX["env"] = importlib.import_module(f"{package}.env")
    CTX["env"].ensure_dependencies()
    global np
    np = importlib.import_module("numpy")
    CTX["scene_build"] = importlib.import_module(f"{package}.scene_build")
    os.makedirs(work, exist_ok=True)
    for name, fn in CHECKS.items():
        if only and name not in only:
            continue
        t = time.perf_counter()
        record(name)(fn)
        results["timings"][f"forces:{name}"] = time.perf_counter() - t


def main() -> None:
    """Alone, or in Blender 3.4: see :mod:`check_runner`."""
    import sys

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # (Blender does not add it)
    import check_runner

    check_runner.main(run)


if __name__ == "__main__":
    main()
