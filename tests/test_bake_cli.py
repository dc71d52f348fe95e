"""``python -m opd_core bake``: exit codes 0 / 2 / 3 / 130, progress lines, summary."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from opd_core.cli import main
from opd_core.pc2 import read_pc2

ROOT = Path(__file__).resolve().parents[1]

SCENE = """
[solver]
fps = 24
frames = 6
substeps = 3
max_speed = {max_speed}

[ground]
height = 0.0

[[body]]
name = "box"
mesh = "box.obj"
location = [0, 0, 0.3]
scale = 0.2
stiffness = 0.5
[body.generator]
num_candidate_centers = 8
"""


@pytest.fixture()
def scene_file(tmp_path):
    (tmp_path / "box.obj").write_text((ROOT / "examples" / "meshes" / "box.obj").read_text())
    path = tmp_path / "scene.toml"
    path.write_text(SCENE.format(max_speed=500.0))
    return path


def test_bake_command_succeeds(scene_file, tmp_path, capsys):
    out = tmp_path / "out"
    status = main(["bake", str(scene_file), "-o", str(out), "--frames", "5", "--substeps", "2",
                   "--iterations", "2"])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    assert "baked 5/5 frames" in captured.out
    assert "frame 5/5" in captured.out  # plain progress lines (not a terminal)
    assert "warnings:" in captured.out and str(out / "box.pc2") in captured.out
    assert read_pc2(out / "box.pc2").frame_count == 5
    settings = json.loads((out / "bake.json").read_text())["settings"]["solver"]
    assert (settings["substeps"], settings["iterations"]) == (2, 2)
    assert captured.err == ""


def test_resume_flag(scene_file, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["bake", str(scene_file), "-o", str(out), "--checkpoint-every", "2", "-q"]) == 0
    reference = (out / "box.pc2").read_bytes()
    assert main(["bake", str(scene_file), "-o", str(out), "--resume", "-q"]) == 0
    assert "no checkpoint" in capsys.readouterr().out
    assert (out / "box.pc2").read_bytes() == reference


def test_guard_exits_3_and_keeps_frames(tmp_path, scene_file, capsys):
    scene_file.write_text(SCENE.format(max_speed=1.0).replace("frames = 6", "frames = 30"))
    out = tmp_path / "out"
    status = main(["bake", str(scene_file), "-o", str(out), "-q"])
    captured = capsys.readouterr()
    assert status == 3
    assert "stopped" in captured.out
    assert "stability guard stopped the bake at frame" in captured.err
    kept = read_pc2(out / "box.pc2").frame_count
    assert 1 <= kept < 30 and f"the {kept} frames before it were kept" in captured.err


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--frames", "0"], "--frames"),
        (["--substeps", "-1"], "--substeps"),
        (["--checkpoint-every", "-2"], "--checkpoint-every"),
    ],
)
def test_bad_arguments_exit_2(scene_file, tmp_path, capsys, args, needle):
    status = main(["bake", str(scene_file), "-o", str(tmp_path / "o"), *args])
    err = capsys.readouterr().err
    assert status == 2 and err.startswith("error: ") and needle in err
    assert len(err.strip().splitlines()) == 1


def test_bad_scene_exits_2_without_traceback(tmp_path):
    """A real process: unknown key → one `error:` line naming the key and the file, status 2."""
    bad = tmp_path / "bad.toml"
    bad.write_text('[solver]\nframez = 3\n')
    proc = subprocess.run(
        [sys.executable, "-m", "opd_core", "bake", str(bad), "-o", str(tmp_path / "o")],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert "'framez'" in lines[0] and "bad.toml" in lines[0]
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "o").exists()


def test_missing_scene_exits_2(tmp_path, capsys):
    assert main(["bake", str(tmp_path / "none.toml"), "-o", str(tmp_path / "o")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_progress_bar_on_a_terminal():
    import io

    from opd_core.commands.bake import Progress

    class Tty(io.StringIO):
        def isatty(self):
            return True

    stream = Tty()
    bar = Progress(stream)
    for done in range(1, 5):
        bar(done, 4, done * 0.5, (4 - done) * 0.5)
    text = stream.getvalue()
    assert text.count("\r") == 4 and "[" + "#" * 30 + "] 4/4 frames" in text and text.endswith("\n")
    assert "frames/s" in text and "left" in text


def test_first_frame_matches_mesh(scene_file, tmp_path):
    from opd_core.scene import Scene

    out = tmp_path / "o"
    assert main(["bake", str(scene_file), "-o", str(out), "-q", "--frames", "2"]) == 0
    body = Scene.load(scene_file).bodies[0]
    np.testing.assert_allclose(read_pc2(out / "box.pc2").positions[0], body.vertices, atol=1e-6)


def test_ctrl_c_exits_130_and_leaves_nothing(scene_file, tmp_path):
    """A real process and a real SIGINT: the bake stops at the next frame, no output is left."""
    import signal
    import time

    scene_file.write_text(SCENE.format(max_speed=500.0).replace("frames = 6", "frames = 100000"))
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "opd_core", "bake", str(scene_file), "-o", str(out), "--checkpoint-every", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
    )
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 120
        for line in proc.stdout:  # wait until frames are being baked
            if line.startswith("frame "):
                break
            assert time.monotonic() < deadline
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert list(out.iterdir()) == []
