"""Drive the installed OPD extension inside the ``bpy`` module (Blender 5.0); run by tests/test_addon_bpy.py.

    python bpy_addon_checks.py EXTENSION.zip WORKDIR SUZANNE.npz [--reinstall]

Every check is recorded (ok + detail) and the script goes on, so one run reports all of them.
The last stdout line is ``OPD-RESULT <json>``.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import sys
import tempfile
import time
import traceback
from typing import Any, Callable

import numpy as np

zip_path, work, npz_path = sys.argv[1], sys.argv[2], sys.argv[3]
reinstall = "--reinstall" in sys.argv
results: dict[str, Any] = {"checks": {}, "timings": {}}


def check(name: str) -> Callable[[Callable[[], Any]], None]:
    def run(fn: Callable[[], Any]) -> None:
        try:
            detail = fn()
            results["checks"][name] = {"ok": True, "detail": "" if detail is None else str(detail)}
        except Exception:  # noqa: BLE001 - recorded, the other checks still run
            results["checks"][name] = {"ok": False, "detail": traceback.format_exc()}
    return run


def finish() -> None:
    print("OPD-RESULT " + json.dumps(results), flush=True)


t0 = time.perf_counter()
import bpy  # noqa: E402
import addon_utils  # noqa: E402

results["timings"]["import_bpy"] = time.perf_counter() - t0
PKG = "bl_ext.user_default.opd"

# ------------------------------------------------------------------ install + enable
t0 = time.perf_counter()
bpy.ops.wm.read_userpref()
installed_dir = bpy.utils.user_resource("EXTENSIONS", path="user_default/opd")
if reinstall or not os.path.isdir(installed_dir):
    status = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
    results["install_status"] = sorted(status)
else:
    addon_utils.enable(PKG, default_set=True)
results["timings"]["install"] = time.perf_counter() - t0
results["installed_dir"] = installed_dir
if not hasattr(bpy.ops.opd, "bake") or not hasattr(bpy.types.Object, "opd"):
    results["checks"]["install"] = {"ok": False, "detail": f"opd operators missing after installing {zip_path}"}
    finish()
    sys.exit(0)
results["checks"]["install"] = {"ok": True, "detail": installed_dir}
# the properties' defaults come from the core's numpy-free opd_core.defaults; nothing else of it yet
light_core = {f"{PKG}.opd_core", f"{PKG}.opd_core.defaults", f"{PKG}.opd_core.errors"}
light_core.add(f"{PKG}.opd_core.presets")  # the material presets' table (issue 18), numpy-free too
heavy = [m for m in ("numba", "scipy", f"{PKG}.output") if m in sys.modules]
heavy += sorted(m for m in sys.modules if m.startswith(f"{PKG}.opd_core") and m not in light_core)
results["checks"]["register_imports_nothing_heavy"] = {
    "ok": not heavy, "detail": f"imported at register: {heavy}; enable took {results['timings']['install']:.2f} s"}
env = importlib.import_module(f"{PKG}.env")
operators = importlib.import_module(f"{PKG}.operators")
bake_job = importlib.import_module(f"{PKG}.bake_job")
scene_build = importlib.import_module(f"{PKG}.scene_build")
convert = importlib.import_module(f"{PKG}.convert")
preview_mod = importlib.import_module(f"{PKG}.particle_preview")
particles_mod = importlib.import_module(f"{PKG}.particles")
jobs_mod = importlib.import_module(f"{PKG}.jobs")
results["numba_cache_dir"] = os.environ.get("NUMBA_CACHE_DIR", "")

# ------------------------------------------------------------------ the scene
for leftover in list(bpy.data.objects):  # the default cube, camera and light
    bpy.data.objects.remove(leftover)
scene = bpy.context.scene
scene.frame_start, scene.frame_end = 1, 24
data = np.load(npz_path)
mesh = bpy.data.meshes.new("Suzanne")
mesh.from_pydata(data["vertices"].tolist(), [], data["faces"].tolist())
mesh.update()
obj = bpy.data.objects.new("Suzanne", mesh)
scene.collection.objects.link(obj)
obj.location = (0.2, -0.1, 1.3)
obj.rotation_euler = (0.4, 0.2, 0.1)
obj.scale = (0.8, 1.0, 0.7)  # non-uniform: simulated in world space, written back in object space
bpy.context.view_layer.objects.active = obj
obj.select_set(True)
obj.opd.role = "SOFT_BODY"
V = len(mesh.vertices)
# the user's own data: a Basis, a key with an animated value (kept at 0 so playback is OPD's only),
# and a modifier; none of it may change
obj.shape_key_add(name="Basis", from_mix=False)
user_key = obj.shape_key_add(name="UserKey", from_mix=False)
user_key.data.foreach_set("co", (convert.get_positions(user_key.data, V) + 0.05).ravel())
for f in (5, 10):
    user_key.value = 0.0
    user_key.keyframe_insert("value", frame=f)
user_mod = obj.modifiers.new("UserSubsurf", "SUBSURF")
user_mod.levels = 1


def key_names() -> list[str]:
    return [kb.name for kb in mesh.shape_keys.key_blocks] if mesh.shape_keys else []


def fcurve_paths() -> list[str]:
    ad = mesh.shape_keys.animation_data if mesh.shape_keys else None
    if ad is None or ad.action is None:
        return []
    from bpy_extras import anim_utils

    bag = anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot)
    return sorted(fc.data_path for fc in bag.fcurves) if bag else []


def snapshot() -> dict[str, Any]:
    h = hashlib.sha256()
    h.update(convert.get_positions(mesh.vertices, V).tobytes())
    for kb in (mesh.shape_keys.key_blocks if mesh.shape_keys else []):
        h.update(kb.name.encode())
        h.update(convert.get_positions(kb.data, V).tobytes())
    return {"keys": key_names(), "fcurves": fcurve_paths(), "modifiers": [(m.name, m.type) for m in obj.modifiers],
            "data": h.hexdigest(), "cache_file": obj.opd.cache_file}


def evaluated(frame: int) -> np.ndarray:
    scene.frame_set(frame)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    m = ev.to_mesh()
    pos = convert.get_positions(m.vertices, len(m.vertices)).copy()
    ev.to_mesh_clear()
    return pos


user_state = {"UserKey": convert.get_positions(user_key.data, V).copy().tobytes()}
reference: dict[str, Any] = {}


@check("property_defaults_equal_core_dataclasses")
def _defaults() -> str:
    import dataclasses
    import math

    solver, generator = env.core_module("solver"), env.core_module("generator")
    report = env.core_module("report")
    body_spec = env.core_module("scene").BodySpec
    # (obj.opd or scene.opd, property, dataclass, field, Blender value per core value); a property
    # of 0 stands for the core's None ("derive it"). Friction sets static and dynamic alike.
    pairs = [
        ("object", "stiffness", solver.Material, "stiffness", 1.0),
        ("object", "damping", solver.Material, "damping", 1.0),
        ("object", "bounce", solver.Material, "bounce", 1.0),
        ("object", "friction", solver.Material, "static_friction", 1.0),
        ("object", "self_collision", solver.Material, "self_collision", 1.0),
        ("object", "density", generator.GeneratorSettings, "density", 1.0),
        ("object", "max_radius", generator.GeneratorSettings, "max_radius", 1.0),
        ("object", "num_candidate_centers", generator.GeneratorSettings, "num_candidate_centers", 1.0),
        ("object", "max_distance_neighbors", generator.GeneratorSettings, "max_distance_neighbors", 1.0),
        ("object", "max_num_neighbors", generator.GeneratorSettings, "max_num_neighbors", 1.0),
        ("scene", "substeps", solver.SolverSettings, "substeps", 1.0),
        ("scene", "iterations", solver.SolverSettings, "iterations", 1.0),
        ("scene", "gravity", solver.SolverSettings, "gravity", 1.0),
        ("scene", "ground_height", solver.Ground, "height", 1.0),
        ("scene", "report_tolerance", report.ReportSettings, "tolerance_pct", 0.01),  # a fraction, not %
        ("scene", "report_max_substeps", report.ReportSettings, "max_substeps", 1.0),
        ("scene", "report_max_iterations", report.ReportSettings, "max_iterations", 1.0),
        ("scene", "report_max_seconds_per_frame", report.ReportSettings, "max_seconds_per_frame", 1.0),
        ("scene", "report_frames", report.ReportSettings, "frames", 1.0),
        # goals and inherited motion (issue 17): the body's own fields
        ("object", "goal_default", body_spec, "goal_weights", 1.0),
        ("object", "goal_stiffness", body_spec, "goal_stiffness", 1.0),
        ("object", "goal_damping", body_spec, "goal_damping", 1.0),
        ("object", "inherit_velocity", body_spec, "inherit_velocity", 1.0),
        ("object", "initial_velocity", body_spec, "velocity", 1.0),
        ("object", "initial_angular_velocity", body_spec, "angular_velocity", 1.0),
    ]
    def same(got: Any, want: Any) -> bool:
        if isinstance(want, bool) or isinstance(got, bool):
            return got is want  # else True == 1
        return math.isclose(got, want, rel_tol=1e-6)  # Blender stores float properties as float32

    fresh = {"object": bpy.data.objects.new("OPD defaults", None), "scene": bpy.data.scenes.new("OPD defaults")}
    wrong = []
    try:
        for owner, prop, cls, name, scale in pairs:
            value = getattr(fresh[owner].opd, prop)
            got = list(value) if prop in ("gravity", "initial_velocity", "initial_angular_velocity") else [value]
            default = {f.name: f.default for f in dataclasses.fields(cls)}[name]
            if default is None:
                want = [0]
            elif isinstance(default, tuple):
                want = list(default)
            else:
                want = [default * scale if isinstance(default, float) else default]
            if len(got) != len(want) or not all(same(g, w) for g, w in zip(got, want)):
                wrong.append(f"{owner}.opd.{prop} = {got} but {cls.__name__}.{name} = {default!r}")
    finally:
        bpy.data.objects.remove(fresh["object"])
        bpy.data.scenes.remove(fresh["scene"])
    assert not wrong, wrong
    return f"{len(pairs)} properties"


def preview_instances(prev: Any) -> list[np.ndarray]:
    """World matrices of the preview's evaluated ellipsoid instances."""
    dg = bpy.context.evaluated_depsgraph_get()
    return [np.array(i.matrix_world) for i in dg.object_instances
            if i.is_instance and i.parent is not None and i.parent.original == prev]


def ellipsoid_matrices(x: np.ndarray, q: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(N, 4, 4): rotation · diag(radii) + centre, what each instance's matrix must be."""
    from_q = env.core_module("quaternion").quat_to_matrix_np(q)
    m = np.zeros((x.shape[0], 4, 4))
    m[:, :3, :3] = from_q * radii[:, None, :]
    m[:, :3, 3] = x
    m[:, 3, 3] = 1.0
    return m


@check("generate")
def _generate() -> str:
    t = time.perf_counter()
    status = bpy.ops.opd.generate(objects="Suzanne")
    results["timings"]["generate"] = time.perf_counter() - t
    assert status == {"FINISHED"}, status
    prev = bpy.data.objects.get(preview_mod.PREFIX + "Suzanne")
    assert prev is not None, "no preview object"
    n = obj.opd.particle_count
    assert n > 0
    # cheap: three points per particle, ellipsoids drawn by instancing, solid orange, in front
    assert len(prev.data.vertices) == 3 * n, (len(prev.data.vertices), n)
    assert [m.type for m in prev.modifiers] == ["NODES"], [m.type for m in prev.modifiers]
    assert prev.show_in_front and prev.hide_select and prev.hide_render and prev.display_type != "WIRE"
    assert tuple(prev.users_collection) == tuple(obj.users_collection), [c.name for c in prev.users_collection]
    assert obj.opd.show_preview, "a fresh preview is shown"
    graph = particles_mod.any_stored_graph(obj)
    assert graph is not None and graph.particle_count == n
    got = np.array(preview_instances(prev))
    want = ellipsoid_matrices(graph.x, graph.q, graph.radii)
    assert got.shape == want.shape, (got.shape, want.shape)
    err = float(np.abs(got - want).max())
    assert err < 1e-5, f"instances are not the particles' ellipsoids (off by {err})"
    # the same inputs again: the stored particles are kept, not generated again
    t = time.perf_counter()
    assert bpy.ops.opd.generate(objects="Suzanne") == {"FINISHED"}
    again = time.perf_counter() - t
    assert particles_mod.any_stored_graph(obj).x.tobytes() == graph.x.tobytes()
    return f"{n} particles, preview {len(prev.data.vertices)} points, instances off by {err:.1e}; again {again:.2f} s"


@check("bake_reuses_the_generated_particles_only_while_their_inputs_hold")
def _reuse() -> str:
    job = bake_job.BakeJob(bpy.context, [obj])
    try:
        assert job.reused == ["Suzanne"] and job.to_generate == [], (job.reused, job.to_generate)
        assert job.scene.bodies[0].graph is not None
    finally:
        job.cleanup()
    changed = []
    for prop, value in (("density", 500.0), ("num_candidate_centers", 300), ("location", (0.2, -0.1, 1.4))):
        old = getattr(obj, prop) if prop == "location" else getattr(obj.opd, prop)
        old = tuple(old) if prop == "location" else old
        setattr(obj if prop == "location" else obj.opd, prop, value)
        bpy.context.view_layer.update()
        job = bake_job.BakeJob(bpy.context, [obj])
        job.cleanup()
        setattr(obj if prop == "location" else obj.opd, prop, old)
        bpy.context.view_layer.update()
        assert job.to_generate == ["Suzanne"], f"{prop} changed but the bake kept the old particles"
        changed.append(prop)
    # a moved vertex changes the key too (the panel's cheap check cannot see it; the bake does)
    co = convert.get_positions(mesh.shape_keys.key_blocks["Basis"].data, V).copy()
    moved = co.copy()
    moved[0, 2] += 0.01
    convert.set_positions(mesh.shape_keys.key_blocks["Basis"].data, moved)
    try:
        job = bake_job.BakeJob(bpy.context, [obj])
        job.cleanup()
        assert job.to_generate == ["Suzanne"], "a moved vertex kept the old particles"
    finally:
        convert.set_positions(mesh.shape_keys.key_blocks["Basis"].data, co)
    return f"reused; regenerated after changing {changed} and a vertex"


@check("core_reference_bake")
def _reference() -> str:
    core_bake = env.core_module("bake")
    pc2 = env.core_module("pc2")
    core_scene = scene_build.build_scene(scene, [obj], [])
    out = tempfile.mkdtemp(prefix="opd_ref_")
    t = time.perf_counter()
    res = core_bake.bake(core_scene, out)
    results["timings"]["core_bake_first"] = time.perf_counter() - t
    reference["pc2"] = pc2.read_pc2(res.pc2_paths["Suzanne"])
    reference["particles"] = res.particles_npz
    assert reference["pc2"].positions.shape == (24, V, 3), reference["pc2"].positions.shape
    moved = float(np.abs(reference["pc2"].positions[-1] - reference["pc2"].positions[0]).max())
    assert moved > 1e-3, f"the body did not move ({moved})"
    return f"max displacement {moved:.3f}"


@check("bake_shape_keys")
def _bake() -> str:
    t = time.perf_counter()
    status = bpy.ops.opd.bake(objects="Suzanne")
    results["timings"]["operator_bake_24"] = time.perf_counter() - t
    assert status == {"FINISHED"}, status
    names = key_names()
    opd = [n for n in names if convert.is_opd_key(n)]
    assert opd == [convert.key_name(f) for f in range(1, 25)], opd[:3]
    assert names[:2] == ["Basis", "UserKey"], names[:3]
    assert "reused from Generate" in obj.opd.last_report, obj.opd.last_report
    return f"{len(opd)} keys; {obj.opd.last_report}"


@check("preview_follows_the_bake")
def _preview_follows() -> str:
    prev = preview_mod.preview_object(obj)
    assert prev is not None
    keys = [kb.name for kb in prev.data.shape_keys.key_blocks] if prev.data.shape_keys else []
    assert [k for k in keys if convert.is_opd_key(k)] == [convert.key_name(f) for f in range(1, 25)], keys[:3]
    parts = env.core_module("bake").load_particles(reference["particles"])
    graph = particles_mod.any_stored_graph(obj)
    worst = 0.0
    for f in (1, 12, 24):
        scene.frame_set(f)
        got = np.array(preview_instances(prev))
        want = ellipsoid_matrices(parts["x"][f - 1], parts["q"][f - 1], graph.radii)
        worst = max(worst, float(np.abs(got - want).max()))
    scene.frame_set(1)
    moved = float(np.abs(parts["x"][-1] - parts["x"][0]).max())
    assert worst < 1e-4 * max(1.0, moved), f"the preview's ellipsoids are off the baked particles by {worst}"
    return f"ellipsoids on the baked particles at frames 1, 12, 24 (off by {worst:.1e}; they moved {moved:.2f} m)"


@check("shape_keys_equal_core_pc2")
def _equal() -> str:
    ref = reference["pc2"].positions
    for i, f in enumerate(range(1, 25)):
        kb = mesh.shape_keys.key_blocks[convert.key_name(f)]
        got = convert.get_positions(kb.data, V)
        assert np.array_equal(got, ref[i]), f"frame {f}: max diff {np.abs(got - ref[i]).max()}"
    return "bit-identical, 24 frames"


@check("shape_keys_play_frame_f_at_frame_f")
def _playback() -> str:
    ref = reference["pc2"].positions
    user_mod.show_viewport = False
    worst = 0.0
    try:
        for i, f in enumerate(range(1, 25)):
            got = evaluated(f)
            err = float(np.abs(got - ref[i]).max())
            worst = max(worst, err)
            assert err < 1e-5, f"frame {f}: evaluated mesh differs from baked frame {f} by {err}"
        before, after = evaluated(0), evaluated(30)
        assert np.abs(before - ref[0]).max() < 1e-5 and np.abs(after - ref[-1]).max() < 1e-5
    finally:
        user_mod.show_viewport = True
    return f"worst {worst:.2e}"


@check("user_data_survives_bake")
def _user_after_bake() -> None:
    assert convert.get_positions(mesh.shape_keys.key_blocks["UserKey"].data, V).tobytes() == user_state["UserKey"]
    assert 'key_blocks["UserKey"].value' in fcurve_paths(), fcurve_paths()[:3]
    assert [m.name for m in obj.modifiers] == ["UserSubsurf"]


@check("rebake_replaces_only_opd_keys")
def _rebake() -> None:
    status = bpy.ops.opd.bake(objects="Suzanne")
    assert status == {"FINISHED"}, status
    names = key_names()
    assert len([n for n in names if convert.is_opd_key(n)]) == 24 and len(names) == 26, names[:4]
    assert len(fcurve_paths()) == 25, len(fcurve_paths())
    assert convert.get_positions(mesh.shape_keys.key_blocks["UserKey"].data, V).tobytes() == user_state["UserKey"]
    got = convert.get_positions(mesh.shape_keys.key_blocks[convert.key_name(24)].data, V)
    assert np.array_equal(got, reference["pc2"].positions[-1]), "re-bake differs from the first bake"


@check("cancel_leaves_object_as_it_was")
def _cancel() -> str:
    before = snapshot()
    original = bake_job.BakeJob._progress

    def progress_then_cancel(self: Any, frame: int, total: int, elapsed: float, remaining: float) -> None:
        original(self, frame, total, elapsed, remaining)
        if frame >= 3:
            self.cancel_requested = True  # what Esc does in the UI

    bake_job.BakeJob._progress = progress_then_cancel
    try:
        status = bpy.ops.opd.bake(objects="Suzanne")
    finally:
        bake_job.BakeJob._progress = original
    assert status == {"CANCELLED"}, status
    after = snapshot()
    assert after == before, f"changed: {before} -> {after}"
    return "unchanged"


@check("error_reports_object_and_fix_and_changes_nothing")
def _error() -> str:
    before = snapshot()
    obj.opd.pin_group = "NoSuchGroup"
    try:
        bpy.ops.opd.bake(objects="Suzanne")
        raise AssertionError("bake with a missing pin group succeeded")
    except RuntimeError as exc:
        message = str(exc)
    finally:
        obj.opd.pin_group = ""
    assert "Suzanne" in message and "NoSuchGroup" in message, message
    assert snapshot() == before
    return message.strip()


@check("every_operator_entry_point_reports_errors")
def _decorated() -> str:
    entry = [(cls, m) for cls in operators.classes for m in ("execute", "invoke", "modal") if m in vars(cls)]
    bare = [f"{cls.__name__}.{m}" for cls, m in entry if getattr(vars(cls)[m], "__wrapped__", None) is None]
    assert not bare, f"not wrapped in reporting.reports_errors: {bare}"
    return f"{len(entry)} entry points"


def _generate_with_check_mesh(planted: Callable[[Any], Any]) -> tuple[str, set[str], list[Any]]:
    """Run opd.generate with scene_build.check_mesh replaced: (bpy.ops error text, status and
    reports of a direct call of the operator's execute)."""
    original = scene_build.check_mesh
    scene_build.check_mesh = planted
    try:
        try:
            bpy.ops.opd.generate(objects="Suzanne")
            message = ""
        except RuntimeError as exc:  # how bpy.ops surfaces both an ERROR report and an exception
            message = str(exc)
        reports: list[Any] = []
        # a stand-in for the operator instance: its methods, plain attributes for its properties
        op = type("Op", (jobs_mod.ModalJob,), {"all": False, "objects": "Suzanne",
                                               "_prepare": operators.OPD_OT_generate._prepare,
                                               "report": lambda self, kind, text: reports.append((sorted(kind), text))})()
        try:
            status = operators.OPD_OT_generate.execute(op, bpy.context)
        except ValueError:
            status = {"RAISED"}
    finally:
        scene_build.check_mesh = original
    return message, status, reports


@check("value_error_in_an_operator_surfaces_as_a_bug")
def _bug_surfaces() -> str:
    count = obj.opd.particle_count

    def planted(o: Any) -> Any:
        raise ValueError("planted bug")

    message, status, reports = _generate_with_check_mesh(planted)
    assert "Traceback" in message and "ValueError: planted bug" in message, message
    assert status == {"RAISED"} and reports == [], (status, reports)
    assert obj.opd.particle_count == count
    return message.splitlines()[0]


@check("opd_error_in_an_operator_is_an_error_report_and_cancels")
def _user_error_reported() -> str:
    errors = env.core_module("errors")

    def planted(o: Any) -> Any:
        raise errors.InputError("the mesh is planted; fix it")

    message, status, reports = _generate_with_check_mesh(planted)
    assert message == "Error: Suzanne: the mesh is planted; fix it\n", message  # no traceback: a report
    assert status == {"CANCELLED"}, status
    assert reports == [(["ERROR"], "Suzanne: the mesh is planted; fix it")], reports
    return message.strip()


@check("info_operator")
def _info() -> None:
    assert bpy.ops.opd.info(objects="Suzanne") == {"FINISHED"}


@check("quality_report_operator")
def _quality_report() -> str:
    s = scene.opd
    s.report_frames, s.report_max_substeps, s.report_max_iterations, s.report_tolerance = 4, 2, 1, 0.5
    s.report_max_seconds_per_frame = 0.5  # the cost cap reaches the core's ReportSettings
    report_job = importlib.import_module(f"{PKG}.report_job")
    job = report_job.ReportJob(bpy.context, [obj])
    assert abs(job.settings.max_seconds_per_frame - 0.5) < 1e-6, job.settings
    # the status follows the core's progress lines (opd_core.report.run), the extension's too
    phases = []
    for line in ("reference 32s×1i and check 64s×1i, 4 frames, 300 particles",
                 "reference's own error 0.1 % (converged)",
                 "  1s×1i: 0.1 s (0.025 s per frame), worst RMS 30 %",
                 "  2s×1i: 0.2 s (0.05 s per frame), worst RMS 9 %",
                 "refining: reference 64s×1i and check 128s×1i",
                 "reference's own error 0.05 % (converged)",
                 "  2 runs measured again against 64s×1i",
                 "extending: no run within 1 % yet (best 9 %); 4s×1i (about 0.1 s per frame), "
                 "4s×2i (about 0.2 s per frame)",
                 "  4s×1i: 0.4 s (0.1 s per frame), worst RMS 3 %"):
        job._say(line)
        phases.append(job.phase)
    assert phases == ["Reference run", "Setting 1/2", "Setting 2/2", "Setting 2/2", "Reference run",
                      "Reference run", "Reference run", "Extending: setting 3/4", "Extending: setting 4/4"], phases
    assert job.status()[1] == 0.75, job.status()
    before = snapshot()
    # the operator's own execute, with a stand-in for the operator that keeps its reports
    reports: list[Any] = []
    op = type("Op", (jobs_mod.ModalJob,), {"all": False, "objects": "Suzanne",
                                           "_prepare": operators.OPD_OT_report._prepare,
                                           "report": lambda self, kind, text: reports.append((sorted(kind), text))})()
    assert operators.OPD_OT_report.execute(op, bpy.context) == {"FINISHED"}
    assert snapshot() == before, "the quality report changed the object"
    doc = json.loads(s.report_json)
    assert [r["label"] for r in doc["rows"]] == ["1s×1i", "2s×1i"], doc["rows"]
    assert all(r["seconds"] > 0 and r["seconds_per_frame"] > 0 and r["rms_worst_pct"] >= 0
               for r in doc["rows"]), doc["rows"]
    with open(os.path.join(doc["folder"], "report.json"), encoding="utf-8") as f:
        summary = json.load(f)["summary"]
    assert abs(summary["max_seconds_per_frame"] - 0.5) < 1e-6, summary["max_seconds_per_frame"]
    # the conclusion: in the panel's data and, as the operator's report, in the info log
    conclusion = doc["conclusion"]
    assert conclusion["kind"] in ("recommended", "none_within_cap", "not_converged"), conclusion
    assert conclusion["text"] and "--max-seconds-per-frame" not in conclusion["text"], conclusion
    kind = ["INFO"] if doc["recommendation"] else ["WARNING"]
    prefix = "quality report: " if doc["recommendation"] else "warning: quality report: "
    assert reports == [(kind, prefix + conclusion["text"])], (reports, conclusion)
    img = bpy.data.images.get("OPD Quality Report")
    assert img is not None and img.get("opd_created") and img.size[0] > 100, img
    assert bpy.ops.opd.report(objects="Suzanne") == {"FINISHED"}  # a second report replaces the image
    assert [i.name for i in bpy.data.images].count("OPD Quality Report") == 1
    if doc["recommendation"]:
        old = (s.substeps, s.iterations)
        assert bpy.ops.opd.apply_recommendation() == {"FINISHED"}
        assert (s.substeps, s.iterations) == (doc["recommendation"]["substeps"], doc["recommendation"]["iterations"])
        s.substeps, s.iterations = old
    s.report_max_seconds_per_frame = type(s).bl_rna.properties["report_max_seconds_per_frame"].default
    return f"converged={doc['converged']}; {reports[0][1]}"


@check("free_bake_removes_exactly_opd_data")
def _free() -> None:
    status = bpy.ops.opd.free_bake(objects="Suzanne")
    assert status == {"FINISHED"}, status
    assert key_names() == ["Basis", "UserKey"], key_names()
    assert fcurve_paths() == ['key_blocks["UserKey"].value'], fcurve_paths()
    assert [m.name for m in obj.modifiers] == ["UserSubsurf"]
    assert convert.get_positions(mesh.shape_keys.key_blocks["UserKey"].data, V).tobytes() == user_state["UserKey"]
    prev = bpy.data.objects.get(preview_mod.PREFIX + "Suzanne")
    assert prev is not None and prev.data.shape_keys is None and [m.type for m in prev.modifiers] == ["NODES"], \
        "free bake must take the preview's motion and leave the particles"
    assert obj.opd.particle_count > 0 and particles_mod.stored_key(obj)


@check("clear_particles_removes_graph_and_preview")
def _clear() -> None:
    assert bpy.ops.opd.clear_particles(objects="Suzanne") == {"FINISHED"}
    assert bpy.data.objects.get(preview_mod.PREFIX + "Suzanne") is None
    assert obj.opd.particle_count == 0 and particles_mod.stored_key(obj) == ""
    assert key_names() == ["Basis", "UserKey"] and [m.name for m in obj.modifiers] == ["UserSubsurf"]


@check("point_cache_plays_same_positions")
def _point_cache() -> str:
    blend = os.path.join(work, "pc_test.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    scene.opd.output = "POINT_CACHE"
    status = bpy.ops.opd.bake(objects="Suzanne")
    assert status == {"FINISHED"}, status
    assert obj.modifiers[0].name == convert.MODIFIER_NAME and obj.modifiers[0].type == "MESH_CACHE", \
        [m.name for m in obj.modifiers]
    assert obj.modifiers[1].name == "UserSubsurf"
    assert obj.opd.cache_file == "//opd_cache/Suzanne.pc2", obj.opd.cache_file
    path = bpy.path.abspath(obj.opd.cache_file)
    assert os.path.isfile(path), path
    pc2 = env.core_module("pc2").read_pc2(path)
    ref = reference["pc2"].positions
    assert np.array_equal(pc2.positions, ref), "cache file differs from the core's bake"
    assert key_names() == ["Basis", "UserKey"], key_names()
    user_mod.show_viewport = False
    try:
        for i, f in enumerate(range(1, 25)):
            got = evaluated(f)
            assert np.array_equal(got, ref[i]), f"frame {f}: max diff {np.abs(got - ref[i]).max()}"
    finally:
        user_mod.show_viewport = True
    status = bpy.ops.opd.free_bake(objects="Suzanne")
    assert status == {"FINISHED"}
    assert [m.name for m in obj.modifiers] == ["UserSubsurf"] and not os.path.exists(path)
    scene.opd.output = "SHAPE_KEYS"
    return "bit-identical through the Mesh Cache modifier, 24 frames"


@check("basis_made_by_opd_is_removed_by_free_bake")
def _basis() -> None:
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2, radius=0.3, location=(6.0, 0.0, 1.0))
    blob = bpy.context.object
    blob.name = "Blob"
    blob.opd.role = "SOFT_BODY"
    scene.frame_start, scene.frame_end = 1, 6
    try:
        assert bpy.ops.opd.bake(objects="Blob") == {"FINISHED"}
        assert blob.data.shape_keys is not None and len(blob.data.shape_keys.key_blocks) == 7
        assert bpy.ops.opd.free_bake(objects="Blob") == {"FINISHED"}
        assert blob.data.shape_keys is None, [kb.name for kb in blob.data.shape_keys.key_blocks]
    finally:
        scene.frame_start, scene.frame_end = 1, 24


@check("several_bodies_and_parenting_bake_together")
def _several() -> str:
    scene.frame_start, scene.frame_end = 1, 6
    try:
        parent = bpy.data.objects.new("Rig", None)
        scene.collection.objects.link(parent)
        parent.location = (-6.0, 2.0, 0.5)
        parent.rotation_euler = (0.0, 0.0, 0.7)
        parent.scale = (1.5, 1.0, 1.0)
        bodies = []
        for i, name in enumerate(("BallA", "BallB")):
            bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2, radius=0.25, location=(-6.0 + 0.8 * i, 0.0, 1.0))
            ball = bpy.context.object
            ball.name = name
            ball.opd.role = "SOFT_BODY"
            bodies.append(ball)
        bodies[1].parent = parent  # parented + non-uniformly scaled through the parent
        bpy.context.view_layer.update()
        core_scene = scene_build.build_scene(scene, bodies, [])
        ref = env.core_module("bake").bake(core_scene, tempfile.mkdtemp(prefix="opd_ref2_"))
        assert bpy.ops.opd.bake(objects="BallA,BallB") == {"FINISHED"}
        pc2 = env.core_module("pc2")
        for ball in bodies:
            expected = pc2.read_pc2(ref.pc2_paths[ball.name]).positions
            n = len(ball.data.vertices)
            keys = [kb for kb in ball.data.shape_keys.key_blocks if convert.is_opd_key(kb.name)]
            assert len(keys) == 6, len(keys)
            for i, kb in enumerate(keys):
                assert np.array_equal(convert.get_positions(kb.data, n), expected[i]), (ball.name, i)
            rest = convert.mesh_vertices(ball.data)
            assert np.abs(expected[0] - rest).max() < 1e-3, "frame 1 is not the rest shape in object space"
        return f"{len(bodies)} bodies, one parented, bit-identical to the core"
    finally:
        scene.frame_start, scene.frame_end = 1, 24


@check("collider_bakes_and_is_left_untouched")
def _collider() -> str:
    scene.frame_start, scene.frame_end = 1, 6
    ball = bpy.data.objects["BallA"]
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(-6.0, 0.0, 0.3))
    box = bpy.context.object
    box.name = "Box"
    box.scale = (1.0, 1.0, 0.2)
    box.opd.role = "COLLIDER"
    box_vertices = convert.get_positions(box.data.vertices, len(box.data.vertices)).copy()
    try:
        status = bpy.ops.opd.bake(objects="BallA")
        assert status == {"FINISHED"}, status
        assert box.data.shape_keys is None and len(box.modifiers) == 0, "the collider was changed"
        assert np.array_equal(convert.get_positions(box.data.vertices, len(box.data.vertices)), box_vertices)
        return "baked with the collider"
    finally:
        box.opd.role = "NONE"
        scene.frame_start, scene.frame_end = 1, 24


@check("resting_soft_body_stays_on_the_ground")
def _resting() -> str:
    """Issue 16: a soft body at rest on the ground shows no visible sinking. An icosphere starts
    1 cm above the scene's ground plane (raised, so its height must be the one used), settles
    over 120 frames at the default substeps, and is baked by the operator; the lowest world
    vertex of its evaluated mesh over the last ten frames is within 0.5 % of its size (the
    bounding-box diagonal) of the ground, and at most 2 % above it (it rests)."""
    s = scene.opd
    props = type(s).bl_rna.properties
    saved = (s.use_ground, s.ground_height, s.substeps, s.iterations, s.output, scene.frame_start, scene.frame_end)
    ground, radius = 0.25, 0.3
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=2, radius=radius, location=(0.0, 8.0, ground + radius + 0.01))
    ball = bpy.context.object
    ball.name = "Resting"
    ball.opd.role = "SOFT_BODY"
    ball.opd.stiffness = 0.3
    ball.opd.num_candidate_centers = 200  # a small body: a bake of a few seconds
    bpy.context.view_layer.update()
    m = np.array(ball.matrix_world)
    rest = convert.mesh_vertices(ball.data) @ m[:3, :3].T + m[:3, 3]
    size = float(np.linalg.norm(np.ptp(rest, axis=0)))
    s.use_ground, s.ground_height = True, ground
    s.substeps, s.iterations = props["substeps"].default, props["iterations"].default
    s.output = "SHAPE_KEYS"
    scene.frame_start, scene.frame_end = 1, 120
    try:
        t = time.perf_counter()
        assert bpy.ops.opd.bake(objects="Resting") == {"FINISHED"}
        results["timings"]["resting_bake_120"] = time.perf_counter() - t
        lowest = {}
        for f in (1,) + tuple(range(111, 121)):
            scene.frame_set(f)
            ev = ball.evaluated_get(bpy.context.evaluated_depsgraph_get())
            mesh_ev = ev.to_mesh()
            local = convert.get_positions(mesh_ev.vertices, len(mesh_ev.vertices)).astype(np.float64)
            mw = np.array(ev.matrix_world)
            ev.to_mesh_clear()
            lowest[f] = float((local @ mw[:3, :3].T + mw[:3, 3])[:, 2].min()) - ground
        assert abs(lowest[1] - 0.01) < 1e-4, f"frame 1 is not the rest shape 1 cm above the ground: {lowest[1]}"
        last = {f: 100.0 * h / size for f, h in lowest.items() if f > 1}
        sunk = {f: v for f, v in last.items() if v < -0.5}
        floating = {f: v for f, v in last.items() if v > 2.0}
        assert not sunk, f"lowest vertex below the ground by more than 0.5 % of the size {size:.3f} m: {sunk}"
        assert not floating, f"the body does not rest on the ground (lowest vertex, % of its size): {floating}"
        return (f"lowest vertex over frames 111-120: {min(last.values()):+.3f} .. {max(last.values()):+.3f} % "
                f"of {size:.3f} m from the ground at z = {ground}; {ball.opd.particle_count} particles, "
                f"bake {results['timings']['resting_bake_120']:.1f} s")
    finally:
        (s.use_ground, s.ground_height, s.substeps, s.iterations, s.output, scene.frame_start,
         scene.frame_end) = saved
        bpy.ops.opd.free_bake(objects="Resting")
        bpy.ops.opd.clear_particles(objects="Resting")
        mesh_data = ball.data
        bpy.data.objects.remove(ball)
        bpy.data.meshes.remove(mesh_data)
        bpy.context.view_layer.objects.active = obj


@check("panels_draw_existing_properties_and_operators")
def _panels() -> str:
    panels = importlib.import_module(f"{PKG}.panels")
    calls: list[str] = []

    class Props:
        """What ``layout.operator`` returns: only the operator's own properties may be set."""

        def __init__(self, idname: str) -> None:
            cat, op = idname.split(".")
            object.__setattr__(self, "_rna", getattr(getattr(bpy.ops, cat), op).get_rna_type())

        def __setattr__(self, name: str, value: Any) -> None:
            assert name in self._rna.properties, f"operator has no property {name!r}"
            calls[-1] += f"({name}={value})"  # the operator call this button makes

    class Layout:
        """Records what a panel draws and checks every property and operator exists."""

        use_property_split = False
        use_property_decorate = False
        enabled = True
        active = True
        scale_y = 1.0
        ui_units_x = 0

        def prop(self, data: Any, name: str, **kw: Any) -> None:
            assert name in data.bl_rna.properties, f"{data} has no property {name!r}"
            calls.append(name)

        def prop_search(self, data: Any, name: str, search_data: Any, search_name: str, **kw: Any) -> None:
            assert name in data.bl_rna.properties and search_name in search_data.bl_rna.properties
            calls.append(name)

        def operator(self, idname: str, **kw: Any) -> Any:
            cat, op = idname.split(".")
            assert hasattr(getattr(bpy.ops, cat), op), idname
            calls.append(idname)
            return Props(idname)

        def label(self, **kw: Any) -> None:
            calls.append("label:" + kw.get("text", ""))

        def progress(self, **kw: Any) -> None:
            calls.append("progress")

        def separator(self) -> None:
            pass

        def row(self, **kw: Any) -> "Layout":
            return Layout()

        column = box = grid_flow = split = row

        def template_icon(self, **kw: Any) -> None:
            calls.append("icon")

    topics = panels.OBJECT_TOPICS + panels.SCENE_TOPICS
    scene.opd.output = "SHAPE_KEYS"
    bpy.context.view_layer.objects.active = obj
    for other in bpy.context.selected_objects:
        other.select_set(False)
    obj.select_set(True)
    drawn: dict[str, list[str]] = {}
    for role in ("SOFT_BODY", "COLLIDER", "NONE"):
        obj.opd.role = role
        for topic in topics:
            if topic.poll(bpy.context):
                calls.clear()
                topic.draw(Layout(), bpy.context)
                drawn[f"{role}:{topic.key}"] = list(calls)
    obj.opd.role = "SOFT_BODY"
    # while a job runs: progress and Cancel instead of the buttons
    saved = jobs_mod.running["job"]
    try:
        for kind in ("BAKE", "GENERATE"):
            jobs_mod.running["job"] = object()
            scene.opd.job, scene.opd.status, scene.opd.progress = kind, "Frame 3/24 · 4.0 fps · 5 s left", 12.5
            for topic in topics:
                calls.clear()
                topic.draw(Layout(), bpy.context)
                drawn[f"{kind}:{topic.key}"] = list(calls)
    finally:
        jobs_mod.running["job"] = saved
        scene.opd.job, scene.opd.status, scene.opd.progress = "NONE", "", 0.0
    assert "opd.bake" in drawn["SOFT_BODY:cache"] and "opd.generate" in drawn["SOFT_BODY:particles"]
    # a collider cannot be baked: no Bake for the selection, only Bake All (other bodies exist)
    assert "opd.bake" not in drawn["COLLIDER:cache"] and "opd.bake(all=True)" in drawn["COLLIDER:cache"], \
        drawn["COLLIDER:cache"]
    assert "COLLIDER:collision" in drawn and "bounce" not in drawn["COLLIDER:collision"]
    assert "NONE:collision" not in drawn and "NONE:material" not in drawn
    for kind in ("BAKE", "GENERATE"):
        busy = drawn[f"{kind}:cache"] + drawn[f"{kind}:particles"]
        assert "opd.bake" not in busy and "opd.cancel" in busy, busy
    assert "progress" in drawn["BAKE:cache"], drawn["BAKE:cache"]
    # Goals and Pins: the pins, the goals, the motion the body starts with (issue 17)
    goals = ["pin_group", "goal_default", "goal_group", "goal_stiffness", "goal_damping", "inherit_velocity",
             "initial_velocity", "initial_angular_velocity"]
    assert [c for c in drawn["SOFT_BODY:goals"] if c in goals] == goals, drawn["SOFT_BODY:goals"]
    # the quality report's cost cap beside its other limits, and the last report's conclusion
    # wrapped into lines that fit the Properties editor's default width
    report_calls = drawn["SOFT_BODY:report"]
    limits = ["report_max_substeps", "report_max_iterations", "report_max_seconds_per_frame"]
    assert [c for c in report_calls if c in limits] == limits, report_calls
    assert report_calls.index("report_max_seconds_per_frame") == report_calls.index("report_max_iterations") + 1
    text = json.loads(scene.opd.report_json)["conclusion"]["text"]
    labels = [c[len("label:"):] for c in report_calls if c.startswith("label:")]
    first = next(k for k, line in enumerate(labels) if line and text.lower().startswith(line.lower()))
    lines = [labels[first]]
    while len(" ".join(lines)) < len(text):
        lines.append(labels[first + len(lines)])
    assert " ".join(lines).lower() == text.lower(), (lines, text)
    widest = panels.CHAR_WIDTH_PX * max(len(line) for line in lines) + 44
    assert len(lines) > 1 and widest <= panels.DEFAULT_REGION_WIDTH, (lines, widest)
    # every panel is registered in both places, scene panels carry the scene icon
    for topic in topics:
        for name in (f"OPD_PT_{topic.key}", f"OPD_PT_sidebar_{topic.key}"):
            assert hasattr(bpy.types, name), name
    assert panels.OPD_PT_physics.bl_context == "physics"
    return f"{len(drawn)} panel drawings"


@check("headless_script_runs_in_bpy")
def _script() -> str:
    import runpy

    blend = os.path.join(work, "script_test.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    script = os.path.join(installed_dir, "opd_bake.py")
    saved_argv = sys.argv
    sys.argv = ["blender", "--", "--objects", "Suzanne", "--frames", "1-3", "--output", "pc2", "--save"]
    try:
        runpy.run_path(script, run_name="__main__")
    finally:
        sys.argv = saved_argv
    assert obj.modifiers[0].name == convert.MODIFIER_NAME, [m.name for m in obj.modifiers]
    path = bpy.path.abspath(obj.opd.cache_file)
    frames = env.core_module("pc2").read_pc2(path).positions.shape[0]
    assert frames == 3, frames
    assert bpy.ops.opd.free_bake(objects="Suzanne") == {"FINISHED"}
    scene.opd.output = "SHAPE_KEYS"
    prev = preview_mod.preview_object(obj)
    assert prev is not None and not [m for m in prev.modifiers if m.type == "MESH_CACHE"], \
        "free bake left the preview's point cache"
    assert not os.path.exists(os.path.join(work, "opd_cache", "OPD_Preview_Suzanne.pc2")), \
        sorted(os.listdir(os.path.join(work, "opd_cache")))
    return f"{script}: 3 frames to {obj.opd.cache_file or path}"


@check("particles_survive_save_and_reload")
def _reload() -> str:
    key = particles_mod.stored_key(obj)
    assert key, "the bake did not keep its particles"
    x = particles_mod.any_stored_graph(obj).x.copy()
    blend = os.path.join(work, "reload_test.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    bpy.ops.wm.open_mainfile(filepath=blend)  # every Python reference to the old data is gone now
    again = bpy.data.objects["Suzanne"]
    assert particles_mod.stored_key(again) == key
    assert np.array_equal(particles_mod.any_stored_graph(again).x, x)
    job = bake_job.BakeJob(bpy.context, [again])
    job.cleanup()
    assert job.reused == ["Suzanne"], (job.reused, job.to_generate)
    return f"{again.opd.particle_count} particles reused after reopening {os.path.basename(blend)}"


# ------------------------------------------------------------------ simulation inside an animated scene
import bpy_animation_checks  # noqa: E402  (beside this script)

bpy_animation_checks.run(check, results, PKG, os.path.join(work, "animation"))

# ------------------------------------------------------------------ material presets (issue 18)
import bpy_presets_checks  # noqa: E402  (beside this script)

bpy_presets_checks.run(check, results, PKG, os.path.join(work, "presets"))

# ------------------------------------------------------------------ plasticity (issue 18)
import bpy_plasticity_checks  # noqa: E402  (beside this script)

bpy_plasticity_checks.run(check, results, PKG, os.path.join(work, "plasticity"))

# ------------------------------------------------------------------ force fields (issue 18)
import bpy_forces_checks  # noqa: E402  (beside this script)

bpy_forces_checks.run(check, results, PKG, os.path.join(work, "forces"))

# ------------------------------------------------------------------ fracture (issue 18)
import bpy_fracture_checks  # noqa: E402  (beside this script)

bpy_fracture_checks.run(check, results, PKG, os.path.join(work, "fracture"))

finish()
