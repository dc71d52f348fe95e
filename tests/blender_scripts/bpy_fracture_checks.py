"""Fracture (issue 18), driven through the add-on in the ``bpy`` module.

Run by bpy_addon_checks.py after its own checks (the installed extension), or alone on the
add-on of this checkout, for development:

    python tests/blender_scripts/bpy_fracture_checks.py WORKDIR [NAME ...]

It uses the helpers of bpy_animation_checks.py (an empty file, small meshes, the core's own
bake of the scene the add-on builds). The last stdout line is ``OPD-RESULT <json>`` when run
alone.
"""

from __future__ import annotations

import importlib
import json
import os
import tempfile
import time
from typing import Any, Callable

import bpy_animation_checks as A  # noqa: E402  (beside this script)

CHECKS: dict[str, Callable[[], Any]] = {}


def check(name: str) -> Callable[[Callable[[], Any]], Callable[[], Any]]:
    def register(fn: Callable[[], Any]) -> Callable[[], Any]:
        CHECKS[name] = fn
        return fn
    return register


@check("fracture_properties_reach_the_core")
def _properties() -> str:
    """Break Strain and the break group become the material's break_strain and the body's
    break_weights (the group's weights, 0 outside it); the defaults are the core's; a missing
    group is an error naming it."""
    import dataclasses

    np = A.np
    env, scene_build = A.CTX["env"], A.CTX["scene_build"]
    solver, scene_mod = env.core_module("solver"), env.core_module("scene")
    A.fresh(1, 4)
    obj = A.ball("Brittle", 0.1, (0.0, 0.0, 0.5))
    defaults = {f.name: f.default for f in dataclasses.fields(scene_mod.BodySpec)}
    assert obj.opd.break_strain == solver.Material().break_strain == 0.0
    assert obj.opd.break_group == "" and defaults["break_weights"] == 1.0
    spec = scene_build.body_spec(obj)
    assert spec.material.break_strain == 0.0 and spec.break_weights == 1.0
    group = obj.vertex_groups.new(name="Cracks")
    group.add([0, 1, 2], 0.5, "REPLACE")
    obj.opd.break_strain, obj.opd.break_group = 0.08, "Cracks"
    spec = scene_build.body_spec(obj)
    w = np.asarray(spec.break_weights)
    assert abs(spec.material.break_strain - 0.08) < 1e-6
    assert w.shape == (len(obj.data.vertices),) and np.allclose(w[:3], 0.5) and np.all(w[3:] == 0.0), w[:5]
    obj.opd.break_group = "Missing"
    try:
        scene_build.body_spec(obj)
        raise AssertionError("a missing break group was accepted")
    except env.core_module("errors").InputError as exc:
        message = str(exc)
    assert "Brittle" in message and "Missing" in message and "Cracks" in message, message
    return message


@check("rigid_body_breaks_on_impact_in_blender")
def _rigid_breaks() -> str:
    """A rigid cube with a break strain dropped 1 m onto the ground: the core's bake of the
    scene the add-on builds reports pieces and the frame of the break, and Blender then shows
    those frames: its mesh is no longer one rigid motion of the cube."""
    np = A.np
    bpy = A.bpy_()
    env, scene_build = A.CTX["env"], A.CTX["scene_build"]
    scene = A.fresh(1, 16, gravity=(0.0, 0.0, -9.81), substeps=8)
    scene.opd.use_ground = True
    cube = A.box("Stone", (0.2, 0.2, 0.2), (0.0, 0.0, 1.1))
    cube.opd.role = "SOFT_BODY"
    cube.opd.stiffness, cube.opd.break_strain = 1.0, 0.05
    cube.opd.num_candidate_centers = 40
    seconds = A.bake("Stone")
    core_scene = scene_build.build_scene(scene, [cube], [])
    result = env.core_module("bake").bake(core_scene, tempfile.mkdtemp(prefix="opd_fracture_"))
    report = json.loads(open(result.bake_json, encoding="utf-8").read())
    (body,) = report["fracture"]
    assert body["pieces"] >= 2 and body["breaks"], body
    pc2 = env.core_module("pc2").read_pc2(result.pc2_paths["Stone"]).positions
    got = A.frames_world(cube, range(1, 17))
    m = np.array(cube.matrix_world)
    want = pc2 @ m[:3, :3].T + m[:3, 3]
    err = float(np.abs(got - want).max())
    assert err < 1e-4, f"Blender shows other frames than the core baked: {err:.3g} m"
    rest = got[0]
    d0 = np.linalg.norm(rest[:, None] - rest[None, :], axis=2)
    d1 = np.linalg.norm(got[-1][:, None] - got[-1][None, :], axis=2)
    spread = float(np.abs(d1 - d0).max())
    assert spread > 0.01, f"the mesh moved as one rigid body (distances changed {spread:.3g} m)"
    return (f"{body['pieces']} pieces {body['piece_vertices']} vertices, first break at frame "
            f"{body['breaks'][0]['frame']}; vertex distances changed up to {spread * 100:.1f} cm; "
            f"bake {seconds:.1f} s")


def run(record: Callable[[str], Callable[[Callable[[], Any]], None]], results: dict[str, Any], package: str,
        work: str, only: list[str] | None = None) -> None:
    """Run the checks (``only`` some) with ``record`` (bpy_addon_checks.check) on the add-on
    ``package``."""
    A.CTX["env"] = importlib.import_module(f"{package}.env")
    A.CTX["env"].ensure_dependencies()
    A.np = importlib.import_module("numpy")
    for mod in ("convert", "evaluated", "scene_build", "output"):
        A.CTX[mod] = importlib.import_module(f"{package}.{mod}")
    A.CTX["work"] = work
    os.makedirs(work, exist_ok=True)
    for name, fn in CHECKS.items():
        if only and name not in only:
            continue
        t = time.perf_counter()
        record(name)(fn)
        results["timings"][f"fracture:{name}"] = time.perf_counter() - t


def main() -> None:
    """Alone, or in Blender 3.4: see :mod:`check_runner`."""
    import sys

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # (Blender does not add it)
    import check_runner

    check_runner.main(run)


if __name__ == "__main__":
    main()
