"""The add-on's pure functions (Blender data ↔ arrays, frame ↔ key mapping, errors → reports),
without Blender.

``blender_addon/__init__.py`` imports ``bpy``, so the Blender-free modules are imported from a
stand-in package ``opd_addon`` whose ``__init__`` never runs.
"""

from __future__ import annotations

import importlib
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from opd_core.errors import InputError, StabilityError

ADDON = Path(__file__).resolve().parents[1] / "blender_addon"


def _load(name: str):
    if "opd_addon" not in sys.modules:
        package = types.ModuleType("opd_addon")
        package.__path__ = [str(ADDON)]
        sys.modules["opd_addon"] = package
    return importlib.import_module(f"opd_addon.{name}")


convert = _load("convert")
env = _load("env")
reporting = _load("reporting")


class _Collection:
    """Stands in for ``mesh.vertices`` / ``key_block.data``: foreach_get/set on "co"."""

    def __init__(self, co):
        self.co = np.asarray(co, dtype=np.float32).copy()

    def __len__(self):
        return len(self.co)

    def foreach_get(self, attr, out):
        assert attr == "co"
        out[:] = self.co.ravel()

    def foreach_set(self, attr, flat):
        assert attr == "co"
        self.co = np.asarray(flat, dtype=np.float32).reshape(-1, 3).copy()


def _value_at(points, frame):
    """CONSTANT interpolation with constant extrapolation, as Blender evaluates it."""
    value = points[0][1]
    for f, v in points:
        if frame >= f:
            value = v
    return value


@pytest.mark.parametrize("first,last", [(1, 1), (1, 24), (-3, 5), (100, 102)])
def test_exactly_one_key_on_at_every_frame(first, last):
    keys = {f: convert.key_value_keyframes(f, first, last) for f in range(first, last + 1)}
    for frame in range(first - 3, last + 4):
        on = [f for f, pts in keys.items() if _value_at(pts, frame) == 1.0]
        shown = min(max(frame, first), last)
        assert on == [shown], (frame, on)


def test_key_names_sort_in_frame_order_and_are_recognised():
    names = [convert.key_name(f) for f in (-12, -1, 0, 1, 9, 10, 250, 99999)]
    assert all(convert.is_opd_key(n) for n in names)
    positive = [convert.key_name(f) for f in (0, 1, 9, 10, 250, 99999)]
    assert sorted(positive) == positive
    for user in ("Basis", "Key 1", "OPD", "OPD.12", "OPD.00001.001", "opd.00001"):
        assert not convert.is_opd_key(user), user
    assert convert.is_opd_data_path(convert.key_data_path(convert.key_name(3)))
    assert not convert.is_opd_data_path('key_blocks["Smile"].value')
    assert not convert.is_opd_data_path(convert.key_data_path(convert.key_name(3)).replace("value", "slider_max"))


@pytest.mark.parametrize("text,expected", [("1-48", (1, 48)), ("12", (12, 12)), (" 5 .. 9 ", (5, 9)), ("-2-3", (-2, 3))])
def test_parse_frames(text, expected):
    assert convert.parse_frames(text) == expected


@pytest.mark.parametrize("text", ["", "a-b", "10-2", "1-"])
def test_parse_frames_rejects_with_the_fix(text):
    with pytest.raises(ValueError, match="START"):
        convert.parse_frames(text)


def test_parse_names():
    assert convert.parse_names(["A,B", " C ", "D,,"]) == ["A", "B", "C", "D"]


def test_matrix_and_transform():
    from opd_core.scene import transform_points  # what opd.generate applies to the mesh

    m = np.eye(4)
    m[:3, :3] = np.diag([2.0, 1.0, 0.5])
    m[:3, 3] = [1.0, 2.0, 3.0]
    arr = convert.matrix_to_array(m.tolist())
    assert arr.dtype == np.float64 and arr.shape == (4, 4)
    pts = np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(transform_points(arr, pts), [[3.0, 3.0, 3.5], [1.0, 2.0, 3.0]])
    with pytest.raises(ValueError):
        convert.matrix_to_array([[1, 0], [0, 1]])


def test_mesh_vertices_prefer_the_reference_key():
    class Key:
        def __init__(self, data):
            self.reference_key = type("KB", (), {"data": data})()

    class Mesh:
        def __init__(self, verts, basis=None):
            self.vertices = _Collection(verts)
            self.shape_keys = None if basis is None else Key(_Collection(basis))

    v = np.arange(12, dtype=np.float64).reshape(4, 3)
    np.testing.assert_array_equal(convert.mesh_vertices(Mesh(v)), v)
    np.testing.assert_array_equal(convert.mesh_vertices(Mesh(v, basis=v + 1)), v + 1)
    assert convert.mesh_vertices(Mesh(v)).dtype == np.float64


def test_positions_round_trip_and_shape_check():
    coll = _Collection(np.zeros((5, 3)))
    pos = np.random.default_rng(0).normal(size=(5, 3))
    convert.set_positions(coll, pos)
    np.testing.assert_array_equal(convert.get_positions(coll, 5), pos.astype(np.float32))
    frames = np.zeros((3, 5, 3), dtype=np.float64)
    assert convert.frames_to_positions(frames, 5, "Obj").dtype == np.float32
    with pytest.raises(InputError, match="Obj.*bake again"):  # a user's edit during the bake: reported
        convert.frames_to_positions(frames, 6, "Obj")


def test_cache_paths_are_blend_relative_and_portable():
    assert convert.cache_file_rel("Suzanne") == "//opd_cache/Suzanne.pc2"
    assert convert.cache_file_rel("a/b c") == "//opd_cache/a_b_c.pc2"
    assert convert.cache_file_rel("...") == "//opd_cache/object.pc2"


def test_shape_key_cost_matches_measurement():
    # DESIGN: 250 frames of an 8k-vertex mesh cost 26 MB (≈ 1.3 MB per 1k vertices per 100 frames)
    assert 20 < convert.shape_key_cost_mb(250, 8000) < 40


@pytest.mark.parametrize("name,fits", [
    (f"numba-0.68.1-cp{sys.version_info.major}{sys.version_info.minor}-cp{sys.version_info.major}"
     f"{sys.version_info.minor}-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl", sys.platform.startswith("linux")),
    ("numba-0.68.1-cp39-cp39-manylinux_2_28_x86_64.whl", False),
    (f"numba-0.68.1-cp{sys.version_info.major}{sys.version_info.minor}-cp{sys.version_info.major}"
     f"{sys.version_info.minor}-win_amd64.whl", sys.platform == "win32"),
])
def test_legacy_wheel_selection(name, fits):
    assert env._wheel_fits(name) is fits


def test_numba_cache_goes_to_a_per_user_folder(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.setitem(sys.modules, "bpy", None)  # no Blender: falls back to the user cache folder
    monkeypatch.setitem(sys.modules, "numba.core.config", None)  # keep this process's numba cache as it is
    folder = env.configure_numba_cache()
    assert folder == tmp_path / "opd" / "numba_cache" and folder.is_dir()
    import os

    assert os.environ["NUMBA_CACHE_DIR"] == str(folder)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "mine"))
    assert env.configure_numba_cache() == tmp_path / "mine"  # the user's choice wins


# ------------------------------------------------------------------ errors → reports
class _Operator:
    """Stands in for an operator: records what it reports."""

    def __init__(self):
        self.reports = []

    def report(self, kind, message):
        self.reports.append((kind, message))


def _operator_raising(exc):
    @reporting.reports_errors
    def execute(self, context):
        raise exc

    return execute


@pytest.mark.parametrize("exc", [
    InputError("Cube: max_radius = -1 must be > 0; give a positive radius"),
    StabilityError("Cube: the guard stopped frame 3; raise substeps", frame=3),
    env.MissingDependencyError("OPD needs numba; install it with pip"),
])
def test_user_errors_become_an_error_report_and_cancel(exc):
    op = _Operator()
    assert _operator_raising(exc)(op, None) == {"CANCELLED"}
    assert op.reports == [({"ERROR"}, str(exc))]


@pytest.mark.parametrize("exc", [ValueError("bug"), KeyError("bug"), LookupError("bug"), ImportError("bug")])
def test_other_errors_are_bugs_and_surface(exc):
    op = _Operator()
    with pytest.raises(type(exc)) as raised:
        _operator_raising(exc)(op, None)
    assert raised.value is exc and op.reports == []


def test_a_finished_operator_passes_through_with_its_own_signature():
    @reporting.reports_errors
    def execute(self, context):
        self.report({"INFO"}, "done")
        return {"FINISHED"}

    @reporting.reports_errors
    def modal(self, context, event):
        return {"PASS_THROUGH"} if event == "TIMER" else {"RUNNING_MODAL"}

    op = _Operator()
    assert execute(op, None) == {"FINISHED"} and op.reports == [({"INFO"}, "done")]
    assert modal(op, None, "TIMER") == {"PASS_THROUGH"}
    # Blender checks the number of positional arguments when it registers an operator
    assert (execute.__code__.co_argcount, modal.__code__.co_argcount) == (2, 3)
    assert (execute.__name__, modal.__name__) == ("execute", "modal")


def test_naming_adds_the_objects_only_where_the_message_names_none():
    with pytest.raises(InputError) as raised:
        with reporting.naming(["Cube", "Ball"]):
            raise InputError("the mesh has no volume; close it")
    assert str(raised.value) == "Cube, Ball: the mesh has no volume; close it"
    with pytest.raises(StabilityError) as guard:
        with reporting.naming(["Cube", "Ball"]):
            raise StabilityError("body Ball: NaN at frame 4", frame=4, particle=7)
    assert str(guard.value) == "body Ball: NaN at frame 4"  # names one already: unchanged
    with pytest.raises(StabilityError) as guard:
        with reporting.naming(["Cube"]):
            raise StabilityError("NaN at frame 4", frame=4, particle=7)
    assert str(guard.value) == "Cube: NaN at frame 4" and (guard.value.frame, guard.value.particle) == (4, 7)
    with pytest.raises(ValueError, match="^bug$"):  # not the user's: left alone
        with reporting.naming(["Cube"]):
            raise ValueError("bug")


def test_missing_core_is_a_missing_dependency(monkeypatch):
    monkeypatch.setattr(env, "_core_name", lambda: "opd_core_not_installed")
    with pytest.raises(env.MissingDependencyError, match="pip install -e"):
        env.light_core_module("errors")
