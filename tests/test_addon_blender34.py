"""The legacy add-on in Debian's Blender 3.4.1: install the zip, bake headless, check the .blend.

Debian's Blender has no numpy; the add-on unpacks its bundled wheels into a per-user folder on
first use (no PYTHONPATH needed). Each step runs ``blender -b`` in a child process.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from blender_scripts import harness

pytestmark = [pytest.mark.blender, pytest.mark.slow]
FRAMES = (1, 12)


def _blender(args, home, timeout=600, factory=False):
    cmd = [harness.blender_34(), "-b", *(["--factory-startup"] if factory else []), *args]
    return harness.run(cmd, harness.child_env(home), timeout=timeout)


@pytest.fixture(scope="module")
def b34(tmp_path_factory):
    zips = harness.built_zips()
    home = harness.CACHE / "b34-home"
    stamp = home / "INSTALLED"
    digest = harness.sha256(zips["legacy"])
    if not (stamp.exists() and stamp.read_text() == digest):
        shutil.rmtree(home, ignore_errors=True)
        home.mkdir(parents=True)
        proc = _blender(["--python", str(harness.SCRIPTS / "b34_install.py"), "--", str(zips["legacy"])], home, factory=True)
        info = harness.result_of(proc, "installing the legacy add-on in Blender 3.4")
        assert info["ok"], proc.stdout[-3000:]
        assert info["version"][:2] == [3, 4], info
        stamp.write_text(digest)
    addon_dir = next(home.glob("scripts/addons/opd"), None)
    assert addon_dir is not None and (addon_dir / "opd_bake.py").is_file(), sorted(home.rglob("opd_bake.py"))
    work = tmp_path_factory.mktemp("b34")
    from opd_core.meshio import load_mesh

    mesh = load_mesh(harness.DATA / "suzanne.ply")
    npz = work / "suzanne.npz"
    np.savez(npz, vertices=mesh.vertices, faces=mesh.faces)
    blend = work / "scene.blend"
    proc = _blender(["--python", str(harness.SCRIPTS / "b34_scene.py"), "--", str(npz), str(blend)], home)
    harness.result_of(proc, "making the test .blend in Blender 3.4")
    shape_blend = work / "shape_keys.blend"
    shutil.copyfile(blend, shape_blend)
    return {"home": home, "addon_dir": addon_dir, "work": work, "blend": blend, "shape_blend": shape_blend,
            "rest": mesh.vertices}


def test_headless_script_bakes_point_cache_and_saves(b34):
    blend = b34["blend"]
    proc = _blender([str(blend), "--python", str(b34["addon_dir"] / "opd_bake.py"), "--",
                     "--objects", "Suzanne", "--frames", f"{FRAMES[0]}-{FRAMES[1]}", "--output", "pc2", "--save"],
                    b34["home"], timeout=900)
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    assert f"OPD bake: frame {FRAMES[1]}/{FRAMES[1]}" in proc.stdout, proc.stdout[-3000:]
    cache = blend.parent / "opd_cache" / "Suzanne.pc2"
    assert cache.is_file(), sorted(blend.parent.rglob("*"))

    out = b34["work"] / "evaluated.npz"
    check = [1, 6, 12]
    proc = _blender([str(blend), "--python", str(harness.SCRIPTS / "b34_verify.py"), "--", str(out),
                     *map(str, check)], b34["home"])
    info = harness.result_of(proc, "reading the baked .blend in Blender 3.4")
    assert info["modifiers"] == [["OPD Cache", "MESH_CACHE"], ["UserBevel", "BEVEL"]], info["modifiers"]
    assert info["cache_file"] == "//opd_cache/Suzanne.pc2"
    from opd_core.pc2 import read_pc2

    pc2 = read_pc2(cache)
    assert pc2.positions.shape == (FRAMES[1] - FRAMES[0] + 1, len(b34["rest"]), 3)
    assert np.all(np.isfinite(pc2.positions))
    np.testing.assert_allclose(pc2.positions[0], b34["rest"], atol=1e-3)  # frame_start is the rest state
    assert np.abs(pc2.positions[-1] - pc2.positions[0]).max() > 1e-3, "nothing moved"
    got = np.load(out)["positions"]
    for i, f in enumerate(check):
        assert np.array_equal(got[i], pc2.positions[f - FRAMES[0]]), f"frame {f} plays back differently"


def test_python_expr_bake_runs_synchronously(b34):
    proc = _blender([str(b34["blend"]), "--python-expr",
                     "import bpy; bpy.context.scene.frame_end = 4; bpy.ops.opd.bake()"], b34["home"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "OPD bake: frame 4/4" in proc.stdout and "Suzanne: baked frames 1-4 to" in proc.stdout, proc.stdout[-3000:]


def test_headless_script_error_exits_nonzero_with_a_clear_message(b34):
    proc = _blender([str(b34["blend"]), "--python", str(b34["addon_dir"] / "opd_bake.py"), "--",
                     "--objects", "Nope", "--frames", "1-4"], b34["home"])
    assert proc.returncode == 1, (proc.returncode, proc.stdout[-2000:])
    assert "OPD error: Nope: no object of that name" in proc.stderr, proc.stderr[-2000:]
    proc = _blender([str(b34["blend"]), "--python", str(b34["addon_dir"] / "opd_bake.py"), "--",
                     "--frames", "9-2"], b34["home"])
    assert proc.returncode == 2 and "START-END" in proc.stderr, proc.stderr[-2000:]


def test_headless_script_bakes_shape_keys_on_the_old_keyframe_api(b34):
    blend = b34["shape_blend"]
    proc = _blender([str(blend), "--python", str(b34["addon_dir"] / "opd_bake.py"), "--",
                     "--objects", "Suzanne", "--frames", "1-6", "--output", "shape_keys", "--save"], b34["home"])
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    out = b34["work"] / "shape_eval.npz"
    check = [1, 2, 4, 6]
    proc = _blender([str(blend), "--python", str(harness.SCRIPTS / "b34_verify.py"), "--", str(out),
                     *map(str, check)], b34["home"])
    info = harness.result_of(proc, "reading the shape-key .blend in Blender 3.4")
    opd_keys = [k for k in info["shape_keys"] if k.startswith("OPD.")]
    assert info["shape_keys"][0] == "Basis" and opd_keys == [f"OPD.{f:05d}" for f in range(1, 7)], info["shape_keys"]
    assert sorted(info["fcurves"]) == sorted(f'key_blocks["{k}"].value' for k in opd_keys), info["fcurves"]
    assert info["modifiers"] == [["UserBevel", "BEVEL"]]
    data = np.load(out)
    names = list(data["key_names"])
    for i, f in enumerate(check):
        key = data["key_data"][names.index(f"OPD.{f:05d}")]
        err = np.abs(data["positions"][i] - key).max()
        assert err < 1e-5, f"frame {f}: the evaluated mesh is not shape key OPD.{f:05d} (off by {err})"
    assert np.abs(data["key_data"][-1] - data["key_data"][0]).max() > 1e-3, "nothing moved"


ANIMATION_CHECKS = [
    "goal_properties_reach_the_core",
    "reading_tells_still_keyframed_and_deformed_objects_apart",
    "goal_one_follows_keyframes",
    "armature_body_plays_without_double_deformation",
    "keyframed_cube_pushes_resting_ball",
    "keyframed_velocity_is_inherited_headless",
]


@pytest.fixture(scope="module")
def b34_animation(b34):
    """Issue 17's checks (tests/blender_scripts/bpy_animation_checks.py) in Blender 3.4: the old
    keyframe API, no ``position`` attribute (meshes read through ``to_mesh``), the modifier moved
    by an operator."""
    work = b34["work"] / "animation"
    proc = _blender(["--python", str(harness.SCRIPTS / "bpy_animation_checks.py"), "--", str(work),
                     "--package", "opd", *ANIMATION_CHECKS], b34["home"], timeout=1200)
    result = harness.result_of(proc, "the animation checks in Blender 3.4")
    assert result["version"][:2] == [3, 4], result["version"]
    return result


@pytest.mark.parametrize("name", ANIMATION_CHECKS)
def test_animated_scene_in_blender_34(b34_animation, name):
    got = b34_animation["checks"].get(name)
    assert got is not None, f"check {name!r} did not run; ran: {sorted(b34_animation['checks'])}"
    assert got["ok"], f"{name} failed:\n{got['detail']}"


MATERIAL_CHECKS = [
    "preset_fills_the_fields",
    "editing_a_preset_field_keeps_the_edit",
    "bake_uses_the_preset",
    "plasticity_properties_reach_the_core",
    "clay_ball_bake_stays_flattened",
    "force_fields_reach_the_core",
    "wind_blows_a_ball_at_its_terminal_speed",
    "fracture_properties_reach_the_core",
    "rigid_body_breaks_on_impact_in_blender",
]


@pytest.fixture(scope="module")
def b34_materials(b34):
    """Issue 18's checks (presets, plasticity, force fields, fracture: the four
    tests/blender_scripts/bpy_*_checks.py) in Blender 3.4's legacy add-on."""
    work = b34["work"] / "materials"
    proc = _blender(["--python", str(harness.SCRIPTS / "b34_materials.py"), "--", str(work),
                     *MATERIAL_CHECKS], b34["home"], timeout=1200)
    result = harness.result_of(proc, "the material checks in Blender 3.4")
    assert result["version"][:2] == [3, 4], result["version"]
    return result


@pytest.mark.parametrize("name", MATERIAL_CHECKS)
def test_materials_in_blender_34(b34_materials, name):
    got = b34_materials["checks"].get(name)
    assert got is not None, f"check {name!r} did not run; ran: {sorted(b34_materials['checks'])}"
    assert got["ok"], f"{name} failed:\n{got['detail']}"
