"""The add-on's pure functions (Blender data ↔ arrays, frame ↔ key mapping), without Blender.

``blender_addon/__init__.py`` imports ``bpy``, so the Blender-free modules are loaded by path.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ADDON = Path(__file__).resolve().parents[1] / "blender_addon"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"opd_addon_{name}", ADDON / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


convert = _load("convert")
env = _load("env")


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
    m = np.eye(4)
    m[:3, :3] = np.diag([2.0, 1.0, 0.5])
    m[:3, 3] = [1.0, 2.0, 3.0]
    arr = convert.matrix_to_array(m.tolist())
    pts = np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(convert.transform_points(arr, pts), [[3.0, 3.0, 3.5], [1.0, 2.0, 3.0]])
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
    with pytest.raises(ValueError, match="Obj.*bake again"):
        convert.frames_to_positions(frames, 6, "Obj")


def test_cache_paths_are_blend_relative_and_portable():
    assert convert.cache_file_rel("Suzanne") == "//opd_cache/Suzanne.pc2"
    assert convert.cache_file_rel("a/b c") == "//opd_cache/a_b_c.pc2"
    assert convert.safe_file_name("...") == "object"


def test_shape_key_cost_matches_measurement():
    # DESIGN: 250 frames of an 8k-vertex mesh cost 26 MB (≈ 1.3 MB per 1k vertices per 100 frames)
    assert 20 < convert.shape_key_cost_mb(250, 8000) < 40


def test_ellipsoid_preview_is_on_the_ellipsoids():
    x = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    q = np.array([[1.0, 0.0, 0.0, 0.0], [np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]])
    radii = np.array([[1.0, 0.5, 0.25], [1.0, 0.5, 0.25]])
    v, f = convert.ellipsoid_preview(x, q, radii, segments=8)
    assert f.max() < len(v) and f.min() >= 0 and f.shape[1] == 3
    per = len(v) // 2
    rot = convert.quat_to_matrices(q)
    for i in range(2):
        local = (v[i * per:(i + 1) * per] - x[i]) @ rot[i]  # into the particle frame
        np.testing.assert_allclose(((local / radii[i]) ** 2).sum(1), 1.0, atol=1e-12)


def test_quaternions_match_rotation_convention():
    # 90° about z maps x to y (w, x, y, z order, like mathutils)
    r = convert.quat_to_matrices(np.array([[np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]]))[0]
    np.testing.assert_allclose(r @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)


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
