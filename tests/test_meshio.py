"""Mesh input: arrays and files become checked (V, 3) float64 / (F, 3) int64 triangles."""

from pathlib import Path

import numpy as np
import pytest

from opd_core.errors import FileFormatError, InputError
from opd_core.meshio import Mesh, load_mesh

DATA = Path(__file__).parent / "data"


def test_quads_and_ngons_become_fans():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 1.5, 0]], float)
    mesh = Mesh.from_arrays(v, [[0, 1, 2, 3], [3, 2, 4], [0, 1, 2, 4, 3]])
    assert mesh.faces.dtype == np.int64 and mesh.faces.shape == (2 + 1 + 3, 3)
    assert mesh.faces[:2].tolist() == [[0, 1, 2], [0, 2, 3]]
    quad = Mesh.from_arrays(v, np.array([[0, 1, 2, 3]]))
    assert quad.faces.tolist() == [[0, 1, 2], [0, 2, 3]]
    assert mesh.vertices.dtype == np.float64 and not mesh.vertices.flags.writeable


@pytest.mark.parametrize(
    "vertices, faces, words",
    [
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [], "no faces"),
        (np.zeros((0, 3)), [[0, 1, 2]], "no vertices"),
        ([[0, 0, np.nan], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], "vertex 0"),
        ([[0, 0, 0], [1, np.inf, 0], [0, 1, 0]], [[0, 1, 2]], "not finite"),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 3]], "outside 0..2"),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1]], "at least 3"),
        ([[0, 0], [1, 0], [0, 1]], [[0, 1, 2]], "(V, 3)"),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.array([[0, 1, 2.5]]), "whole numbers"),
    ],
)
def test_bad_arrays_name_the_problem(vertices, faces, words):
    with pytest.raises(InputError, match="mesh") as info:
        Mesh.from_arrays(vertices, faces)
    assert words in str(info.value)


@pytest.mark.parametrize("name", ["bunny.ply", "suzanne.ply", "Duck.glb", "teapot.stl", "fandisk.obj"])
def test_every_test_mesh_loads(name):
    mesh = load_mesh(DATA / name)
    assert mesh.vertices.ndim == 2 and mesh.vertices.shape[1] == 3
    assert mesh.faces.shape[1] == 3 and mesh.faces.shape[0] > 100
    assert mesh.faces.max() < mesh.vertices.shape[0]
    assert np.all(np.isfinite(mesh.vertices))


def test_soup_stays_unwelded():
    mesh = load_mesh(DATA / "suzanne.ply")
    # an unwelded soup: more vertices than a welded mesh with this many faces could need
    unique = np.unique(np.round(mesh.vertices, 9), axis=0).shape[0]
    assert mesh.vertices.shape[0] > unique


def test_off_file_and_missing_and_bad_files(tmp_path):
    off = tmp_path / "tet.off"
    off.write_text("OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n")
    assert load_mesh(off).faces.shape == (4, 3)
    with pytest.raises(FileFormatError, match="does not exist"):
        load_mesh(tmp_path / "missing.ply")
    odd = tmp_path / "mesh.xyz"
    odd.write_text("0 0 0\n")
    with pytest.raises(FileFormatError, match="suffix"):
        load_mesh(odd)
    broken = tmp_path / "broken.glb"
    broken.write_bytes(b"glTF\x02\x00\x00\x00garbage")
    with pytest.raises(FileFormatError, match="cannot be read"):
        load_mesh(broken)
    points_only = tmp_path / "points.obj"
    points_only.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(OPDErrorTypes):
        load_mesh(points_only)


OPDErrorTypes = (InputError, FileFormatError)
