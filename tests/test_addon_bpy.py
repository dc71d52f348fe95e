"""The OPD extension inside the real ``bpy`` 5.0.1 module: install the built zip, then drive it.

One child process (tests/blender_scripts/bpy_addon_checks.py) installs the extension with
``bpy.ops.extensions.package_install_files`` and runs every check on Suzanne; each test below
asserts one of them, so a failure names what broke. Baking needs the core's bake (issue 4). The
same process then runs the checks of simulation inside an animated scene (issue 17,
tests/blender_scripts/bpy_animation_checks.py) in an empty file of their own, and the material
presets' (issue 18, tests/blender_scripts/bpy_presets_checks.py).
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

from blender_scripts import harness

pytestmark = [pytest.mark.blender, pytest.mark.slow]


@pytest.fixture(scope="module")
def checks(tmp_path_factory):
    zips = harness.built_zips()
    work = tmp_path_factory.mktemp("bpy_addon")
    from opd_core.meshio import load_mesh

    mesh = load_mesh(harness.DATA / "suzanne.ply")
    npz = work / "suzanne.npz"
    np.savez(npz, vertices=mesh.vertices, faces=mesh.faces)
    home = harness.CACHE / "bpy-home"
    stamp = home / "INSTALLED"
    digest = harness.sha256(zips["extension"])
    fresh = not (stamp.exists() and stamp.read_text() == digest)
    if fresh:
        import shutil

        shutil.rmtree(home, ignore_errors=True)
        home.mkdir(parents=True)
    cmd = [sys.executable, str(harness.SCRIPTS / "bpy_addon_checks.py"), str(zips["extension"]), str(work), str(npz)]
    if fresh:
        cmd.append("--reinstall")
    proc = harness.run(cmd, harness.child_env(home), timeout=900)
    result = harness.result_of(proc, "bpy add-on checks")
    if result["checks"].get("install", {}).get("ok"):
        stamp.write_text(digest)
    (harness.CACHE / "bpy-timings.json").write_text(__import__("json").dumps(result["timings"], indent=1))
    result["stdout"] = proc.stdout
    return result


def _assert(checks, name):
    got = checks["checks"].get(name)
    assert got is not None, f"check {name!r} did not run; ran: {sorted(checks['checks'])}"
    assert got["ok"], f"{name} failed:\n{got['detail']}"


@pytest.mark.parametrize("name", [
    "install",
    "register_imports_nothing_heavy",
    "property_defaults_equal_core_dataclasses",
    "generate",
    "bake_reuses_the_generated_particles_only_while_their_inputs_hold",
    "core_reference_bake",
    "bake_shape_keys",
    "preview_follows_the_bake",
    "shape_keys_equal_core_pc2",
    "shape_keys_play_frame_f_at_frame_f",
    "user_data_survives_bake",
    "rebake_replaces_only_opd_keys",
    "cancel_leaves_object_as_it_was",
    "error_reports_object_and_fix_and_changes_nothing",
    "every_operator_entry_point_reports_errors",
    "value_error_in_an_operator_surfaces_as_a_bug",
    "opd_error_in_an_operator_is_an_error_report_and_cancels",
    "info_operator",
    "quality_report_operator",
    "free_bake_removes_exactly_opd_data",
    "clear_particles_removes_graph_and_preview",
    "point_cache_plays_same_positions",
    "basis_made_by_opd_is_removed_by_free_bake",
    "several_bodies_and_parenting_bake_together",
    "collider_bakes_and_is_left_untouched",
    "resting_soft_body_stays_on_the_ground",
    "panels_draw_existing_properties_and_operators",
    "headless_script_runs_in_bpy",
    "particles_survive_save_and_reload",
    # simulation inside an animated scene (issue 17): tests/blender_scripts/bpy_animation_checks.py
    "goal_properties_reach_the_core",
    "reading_tells_still_keyframed_and_deformed_objects_apart",
    "goal_one_follows_keyframes",
    "goal_partial_lags_overshoots_settles",
    "armature_body_plays_without_double_deformation",
    "pins_follow_keyframes",
    "keyframed_cube_pushes_resting_ball",
    "armature_swung_paddle_pushes_resting_ball",
    "box_rides_a_keyframed_platform",
    "keyframed_velocity_is_inherited_headless",
    # material presets (issue 18): tests/blender_scripts/bpy_presets_checks.py
    "preset_fills_the_fields",
    "editing_a_preset_field_keeps_the_edit",
    "bake_uses_the_preset",
    # plasticity (issue 18): tests/blender_scripts/bpy_plasticity_checks.py
    "plasticity_properties_reach_the_core",
    "clay_ball_bake_stays_flattened",
    # force fields (issue 18): tests/blender_scripts/bpy_forces_checks.py
    "force_fields_reach_the_core",
    "wind_blows_a_ball_at_its_terminal_speed",
    # fracture (issue 18): tests/blender_scripts/bpy_fracture_checks.py
    "fracture_properties_reach_the_core",
    "rigid_body_breaks_on_impact_in_blender",
])
def test_bpy_addon(checks, name):
    _assert(checks, name)


def test_numba_cache_in_per_user_folder(checks):
    cache = checks["numba_cache_dir"]
    assert cache.startswith(str(harness.CACHE / "bpy-home")), cache
    assert "numba_cache" in cache


def test_headless_bake_prints_progress(checks):
    out = checks["stdout"]
    assert "OPD bake: frame 24/24" in out, out[-3000:]
