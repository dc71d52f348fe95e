"""Material presets (issue 18) through the add-on in the ``bpy`` module: ``obj.opd.preset``.

Run by bpy_addon_checks.py after its own checks (the installed extension), or alone on the
add-on of this checkout, for development:

    python tests/blender_scripts/bpy_presets_checks.py WORKDIR [NAME ...]

Each check starts from an empty file. The last stdout line is ``OPD-RESULT <json>`` when run
alone.
"""

from __future__ import annotations

import importlib
import math
import os
import time
from typing import Any, Callable

#: name → function, in the order they run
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


def fresh_ball(name: str, location: tuple[float, float, float] = (0.0, 0.0, 0.3)) -> Any:
    """An empty file's soft-body ico sphere (10 cm) with few particles, 4 frames, ground on."""
    bpy = bpy_()
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 24, 1.0
    scene.frame_start, scene.frame_end = 1, 4
    scene.opd.substeps, scene.opd.output, scene.opd.use_ground = 4, "SHAPE_KEYS", True
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2, radius=0.05, location=location)
    obj = bpy.context.object
    obj.name = name
    obj.opd.role = "SOFT_BODY"
    obj.opd.num_candidate_centers = 30
    return obj


def table() -> Any:
    return CTX["env"].light_core_module("presets")


def differing(o: Any, values: dict[str, float]) -> list[str]:
    """The preset keys ``obj.opd`` has whose value is not ``values``' (float32: to 1e-6)."""
    return [f"{k} = {getattr(o, k)!r}, not {v!r}" for k, v in values.items()
            if hasattr(o, k) and not math.isclose(float(getattr(o, k)), v, rel_tol=1e-6, abs_tol=1e-7)]


# ------------------------------------------------------------------ the checks
@check("preset_fills_the_fields")
def _fills() -> str:
    """The selector lists Custom and the core's seven presets with their names and
    descriptions; choosing one fills every field it sets, and the selector then shows it."""
    P = table()
    obj = fresh_ball("Presets")
    o = obj.opd
    assert o.preset == "CUSTOM", o.preset
    items = o.bl_rna.properties["preset"].enum_items
    assert [i.identifier for i in items] == ["CUSTOM"] + [n.upper() for n in P.NAMES], [i.identifier for i in items]
    for item in list(items)[1:]:
        p = P.PRESETS[item.identifier.lower()]
        assert item.name == p["label"] and item.description == p["description"], item.identifier
    filled = []
    for name in P.NAMES:
        o.preset = name.upper()
        wrong = differing(o, P.preset_values(name))
        assert not wrong, (name, wrong)
        assert o.preset == name.upper(), (name, o.preset)
        filled.append(name)
    shown = [k for k in P.KEYS if hasattr(o, k)]
    for key in ("stiffness", "damping", "bounce", "friction", "density"):
        assert key in shown, key
    return f"{len(filled)} presets fill {', '.join(shown)}"


@check("editing_a_preset_field_keeps_the_edit")
def _edit() -> str:
    """After choosing Clay, an edited field keeps its value, the other fields keep Clay's and the
    selector shows Custom (it never names a material the fields are not); putting the value back
    shows Clay again; choosing Custom changes no field."""
    P = table()
    obj = fresh_ball("Edited")
    o = obj.opd
    o.preset = "CLAY"
    clay = P.preset_values("clay")
    o.stiffness = 0.77
    assert abs(o.stiffness - 0.77) < 1e-6, o.stiffness
    assert o.preset == "CUSTOM", o.preset
    rest = {k: v for k, v in clay.items() if k != "stiffness"}
    assert not differing(o, rest), differing(o, rest)
    o.stiffness = clay["stiffness"]
    assert o.preset == "CLAY", o.preset
    o.friction = 0.05                               # a field shown in the Collision panel
    assert o.preset == "CUSTOM" and abs(o.friction - 0.05) < 1e-6, (o.preset, o.friction)
    o.friction = clay["friction"]
    before = {k: getattr(o, k) for k in P.KEYS if hasattr(o, k)}
    o.preset = "CUSTOM"
    assert {k: getattr(o, k) for k in before} == before, "choosing Custom changed a field"
    assert o.preset == "CUSTOM", o.preset
    return "an edit kept; Custom shown; the value restored shows Clay; Custom changes nothing"


@check("bake_uses_the_preset")
def _bake() -> str:
    """The preset's values reach the core (the body's Material and the generator's density, the
    plasticity and fracture fields where the add-on passes them) and the bake runs with them."""
    P = table()
    solver = CTX["env"].core_module("solver")
    obj = fresh_ball("Glass")
    obj.opd.preset = "GLASS"
    spec = CTX["scene_build"].body_spec(obj)
    want = solver.Material(**P.material_fields("glass"))
    got = spec.material
    for key in ("stiffness", "damping", "bounce", "static_friction", "dynamic_friction"):
        assert math.isclose(getattr(got, key), getattr(want, key), rel_tol=1e-6), (key, getattr(got, key))
    for key in ("plastic_yield", "plastic_creep", "plastic_max", "break_strain"):
        if hasattr(obj.opd, key):  # the add-on shows it: the bake must get it
            assert math.isclose(getattr(got, key), getattr(want, key), rel_tol=1e-6, abs_tol=1e-9), key
    assert math.isclose(spec.generator.density, P.preset_values("glass")["density"], rel_tol=1e-6)
    t = time.perf_counter()
    status = bpy_().ops.opd.bake(objects=obj.name)
    assert status == {"FINISHED"}, status
    keys = obj.data.shape_keys
    assert keys is not None and len(keys.key_blocks) > 3, "no baked shape keys"
    return (f"stiffness {got.stiffness:g}, friction {got.static_friction:g}, density "
            f"{spec.generator.density:g}; baked {obj.opd.baked_frames} frames in {time.perf_counter() - t:.1f} s")


# ------------------------------------------------------------------ running
def run(record: Callable[[str], Callable[[Callable[[], Any]], None]], results: dict[str, Any], package: str,
        work: str, only: list[str] | None = None) -> None:
    """Run the checks (``only`` some) with ``record`` (bpy_addon_checks.check) on the add-on
    ``package``."""
    CTX["env"] = importlib.import_module(f"{package}.env")
    CTX["env"].ensure_dependencies()  # numpy first: scene_build needs it
    CTX["scene_build"] = importlib.import_module(f"{package}.scene_build")
    CTX["work"] = work
    os.makedirs(work, exist_ok=True)
    for name, fn in CHECKS.items():
        if only and name not in only:
            continue
        t = time.perf_counter()
        record(name)(fn)
        results["timings"][f"presets:{name}"] = time.perf_counter() - t


def main() -> None:
    """Alone, or in Blender 3.4: see :mod:`check_runner`."""
    import sys

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # (Blender does not add it)
    import check_runner

    check_runner.main(run)


if __name__ == "__main__":
    main()
