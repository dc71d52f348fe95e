"""``python -m opd_core generate``: summary, graph file, preview; user errors exit 2 with one line."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from opd_core.cli import main
from opd_core.graph import ParticleGraph

DATA = Path(__file__).parent / "data"
ROOT = Path(__file__).resolve().parents[1]


def test_generate_prints_summary_and_writes_files(tmp_path, capsys):
    out, preview = tmp_path / "duck.npz", tmp_path / "duck.ply"
    rc = main(["generate", str(DATA / "Duck.glb"), "-o", str(out), "--num-candidate-centers", "300",
               "--seed", "2", "--density", "500", "--preview", str(preview)])
    assert rc == 0
    text = capsys.readouterr().out
    for word in ("particles:", "edges:", "degree:", "components:", "coverage:", "seconds:"):
        assert word in text
    g = ParticleGraph.load(out)
    assert f"particles: {g.particle_count}" in text and f"edges: {g.edge_count}" in text
    deg = g.degrees()
    assert f"degree: {deg.min()}..{deg.max()}" in text
    assert g.meta["settings"]["seed"] == 2 and g.meta["settings"]["density"] == 500.0
    assert np.allclose(g.m, 500.0 * 4 / 3 * np.pi * g.radii.prod(axis=1))
    import trimesh

    mesh = trimesh.load(preview, process=False)
    assert len(mesh.faces) % g.particle_count == 0 and mesh.is_winding_consistent
    # each ellipsoid is closed and outward: volumes add up to the particles' volume
    assert np.isclose(mesh.volume, (4 / 3 * np.pi * g.radii.prod(axis=1)).sum(), rtol=0.25)


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--max-radius", "-1"], "max_radius = -1.0 must be > 0"),
        (["--num-candidate-centers", "0"], "num_candidate_centers = 0"),
        (["--max-num-neighbors", "0"], "max_num_neighbors = 0"),
        (["--max-distance-neighbors", "0"], "max_distance_neighbors = 0.0"),
        (["--density", "-5"], "density = -5.0"),
        (["--preview", "x.obj"], "preview"),
    ],
)
def test_bad_parameters_exit_2_without_output(tmp_path, capsys, extra, words):
    out = tmp_path / "g.npz"
    rc = main(["generate", str(DATA / "bunny.ply"), "-o", str(out), *extra])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: ") and words in err and err.count("\n") == 1
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_a_radius_larger_than_the_mesh_gives_one_particle_and_a_warning(tmp_path, capsys):
    out = tmp_path / "g.npz"
    rc = main(["generate", str(DATA / "bunny.ply"), "-o", str(out), "--max-radius", "1000"])
    captured = capsys.readouterr()
    assert rc == 0 and "particles: 1\n" in captured.out
    assert captured.err.startswith("warning: max_radius = 1000 m is about this mesh's size or larger")
    assert "give max_radius <=" in captured.err
    assert ParticleGraph.load(out).particle_count == 1


def test_bad_mesh_files_exit_2(tmp_path, capsys):
    nan_obj = tmp_path / "nan.obj"
    nan_obj.write_text("v 0 0 0\nv 1 0 nan\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\nf 1 4 2\nf 2 4 3\n")
    empty = tmp_path / "empty.obj"
    empty.write_text("v 0 0 0\nv 1 0 0\n")
    for mesh in (nan_obj, empty, tmp_path / "missing.stl"):
        out = tmp_path / "g.npz"
        rc = main(["generate", str(mesh), "-o", str(out)])
        err = capsys.readouterr().err
        assert rc == 2 and err.startswith("error: ") and err.count("\n") == 1, err
        assert not out.exists()
    rc = main(["generate", str(DATA / "bunny.ply"), "-o", str(tmp_path / "g.txt")])
    assert rc == 2 and ".npz" in capsys.readouterr().err


def test_real_process_exit_status_and_single_error_line(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = tmp_path / "g.npz"
    proc = subprocess.run(
        [sys.executable, "-m", "opd_core", "generate", str(DATA / "teapot.stl"), "-o", str(out),
         "--num-candidate-centers", "-3"],
        capture_output=True, text=True, env=env, timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.startswith("error: ") and proc.stderr.count("\n") == 1
    assert "Traceback" not in proc.stderr and not out.exists()
    proc = subprocess.run(
        [sys.executable, "-m", "opd_core", "generate", "--bogus"], capture_output=True, text=True,
        env=env, timeout=60,
    )
    assert proc.returncode == 2 and proc.stderr.startswith("error: ")
