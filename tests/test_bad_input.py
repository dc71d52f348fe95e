"""Issue 6's bad-input matrix across the command-line entry points: every unreadable, truncated,
empty or out-of-range input exits with status 2 and one ``error:`` line naming the input, never a
traceback, and leaves no output behind. (Each module's own tests go deeper: test_scene,
test_pc2, test_graph_file, test_generator_errors, test_cli_generate, test_bake_cli.)"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from opd_core.cli import main

DATA = Path(__file__).parent / "data"


def _run(capsys, argv):
    code = main(argv)
    err = capsys.readouterr().err
    return code, err


def _expect_user_error(code, err, *needles):
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, err
    assert lines and lines[-1].startswith("error: "), err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in err, (needle, err)


@pytest.fixture()
def files(tmp_path):
    """Broken inputs of every kind, built in the test."""
    out = {}
    ply = (DATA / "bunny.ply").read_bytes()
    out["truncated_ply"] = tmp_path / "truncated.ply"
    out["truncated_ply"].write_bytes(ply[: len(ply) // 3])
    out["empty_obj"] = tmp_path / "empty.obj"
    out["empty_obj"].write_text("# nothing\n")
    out["nan_obj"] = tmp_path / "nan.obj"
    out["nan_obj"].write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    out["single_triangle"] = tmp_path / "tri.obj"
    out["single_triangle"].write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    out["garbage_npz"] = tmp_path / "graph.npz"
    out["garbage_npz"].write_bytes(b"PK\x03\x04 definitely not a zip")
    out["truncated_toml"] = tmp_path / "scene.toml"
    out["truncated_toml"].write_text('[solver]\nfps = 24\n[[body]]\nname = "a"\nmesh = "')
    shutil.copy(DATA / "bunny.ply", tmp_path / "bunny.ply")
    out["negative_density_toml"] = tmp_path / "neg.toml"
    out["negative_density_toml"].write_text('[[body]]\nname = "b"\nmesh = "bunny.ply"\ndensity = -5.0\n')
    out["nan_mesh_toml"] = tmp_path / "nanmesh.toml"
    out["nan_mesh_toml"].write_text('[[body]]\nname = "b"\nmesh = "nan.obj"\n')
    return out


@pytest.mark.parametrize("key,needle", [
    ("truncated_ply", "truncated.ply"),
    ("empty_obj", "empty.obj"),
    ("nan_obj", "nan.obj"),
])
def test_generate_rejects_unusable_meshes(capsys, files, tmp_path, key, needle):
    out = tmp_path / "g.npz"
    code, err = _run(capsys, ["generate", str(files[key]), "-o", str(out)])
    _expect_user_error(code, err, needle)
    assert not out.exists()


def test_single_triangle_is_a_sheet_or_a_clear_error(capsys, files, tmp_path):
    out = tmp_path / "g.npz"
    code = main(["generate", str(files["single_triangle"]), "-o", str(out)])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert (code == 0 and out.exists()) or (code == 2 and not out.exists() and "error: " in err)


@pytest.mark.parametrize("params", [["--max-radius", "0"], ["--density", "-1"], ["--max-num-neighbors", "0"],
                                    ["--num-candidate-centers", "-3"], ["--max-distance-neighbors", "nan"]])
def test_generate_rejects_bad_parameters(capsys, tmp_path, params):
    out = tmp_path / "g.npz"
    code, err = _run(capsys, ["generate", str(DATA / "bunny.ply"), "-o", str(out), *params])
    _expect_user_error(code, err)
    assert not out.exists()


def test_bench_step_rejects_a_broken_graph(capsys, files):
    code, err = _run(capsys, ["bench-step", str(files["garbage_npz"]), "--steps", "2"])
    _expect_user_error(code, err, "graph.npz")


def test_bench_step_rejects_a_graph_with_nan(capsys, tmp_path):
    from opd_core.generator import generate_graph
    from opd_core.meshio import load_mesh

    mesh = load_mesh(DATA / "bunny.ply")
    g = generate_graph(mesh.vertices, mesh.faces)
    arrays = {k: getattr(g, k) for k in ("x", "q", "radii", "m", "nbr_ptr", "nbr_idx", "body")}
    arrays["x"] = arrays["x"].copy()
    arrays["x"][3, 1] = np.nan
    bad = tmp_path / "nan_graph.npz"
    np.savez(bad, meta=np.array("{}"), **arrays)
    code, err = _run(capsys, ["bench-step", str(bad), "--steps", "2"])
    _expect_user_error(code, err, "nan_graph.npz")


@pytest.mark.parametrize("command", ["bake", "report"])
@pytest.mark.parametrize("key,needle", [
    ("truncated_toml", "scene.toml"),
    ("negative_density_toml", "density"),
    ("nan_mesh_toml", "nan.obj"),
])
def test_scene_entry_points_reject_bad_scenes(capsys, files, tmp_path, command, key, needle):
    out = tmp_path / f"out_{command}"
    code, err = _run(capsys, [command, str(files[key]), "-o", str(out)])
    _expect_user_error(code, err, needle)
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.parametrize("command", ["bake", "report"])
def test_missing_scene(capsys, tmp_path, command):
    code, err = _run(capsys, [command, str(tmp_path / "nope.toml"), "-o", str(tmp_path / "o")])
    _expect_user_error(code, err, "nope.toml")
    assert not (tmp_path / "o").exists()


def test_truncated_pc2_is_a_clear_error(tmp_path):
    from opd_core.errors import FileFormatError
    from opd_core.pc2 import read_pc2, write_pc2

    path = tmp_path / "a.pc2"
    write_pc2(path, np.zeros((3, 5, 3), np.float32), start_frame=1.0, sample_rate=1.0)
    data = path.read_bytes()
    path.write_bytes(data[:-7])
    with pytest.raises(FileFormatError, match="a.pc2"):
        read_pc2(path)
