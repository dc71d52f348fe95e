"""The add-on as an artist meets it: Debian's Blender 3.4 in a real window (under Xvfb), the legacy
zip installed, generate → modal bake → undo/redo → Esc on a second bake → free bake.

Headless Blender runs ``execute`` for ``INVOKE_DEFAULT`` (no modal operators, no timers), so only
a window tests the bake artists click. One Blender session (tests/blender_scripts/window_session.py)
does everything; each test below asserts one of its checks, so a failure names what broke.
Screenshots of the panel, the viewport, the sidebar and the status bar go to
``out/test-artifacts/window/`` (look at them after a change to the panels).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from blender_scripts import harness

pytestmark = [pytest.mark.blender, pytest.mark.slow]
ARTIFACTS = harness.ROOT / "out" / "test-artifacts" / "window"
SCREEN = "1280x800x24"  # Blender's default layout at this size: the Properties editor is 222 px wide


def _xvfb() -> tuple[subprocess.Popen, str]:
    """Start a virtual X display of our own; returns (process, DISPLAY)."""
    exe = shutil.which("Xvfb")
    if exe is None:
        raise AssertionError("Xvfb is not installed; run: bash scripts/setup.sh --blender")
    read, write = os.pipe()
    proc = subprocess.Popen([exe, "-displayfd", str(write), "-screen", "0", SCREEN, "-nolisten", "tcp"],
                            pass_fds=(write,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write)
    with os.fdopen(read) as f:
        number = f.readline().strip()  # Xvfb writes it once the display accepts clients
    if not number:
        proc.kill()
        raise AssertionError("Xvfb did not start (no display number)")
    return proc, f":{number}"


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    zips = harness.built_zips()
    home = harness.CACHE / "b34-home"  # shared with test_addon_blender34.py: one install, warm numba cache
    stamp = home / "INSTALLED"
    digest = harness.sha256(zips["legacy"])
    env = harness.child_env(home)
    if not (stamp.exists() and stamp.read_text() == digest):
        shutil.rmtree(home, ignore_errors=True)
        home.mkdir(parents=True)
        proc = harness.run([harness.blender_34(), "-b", "--factory-startup", "--python",
                            str(harness.SCRIPTS / "b34_install.py"), "--", str(zips["legacy"])], env, timeout=600)
        assert harness.result_of(proc, "installing the legacy add-on in Blender 3.4")["ok"]
        stamp.write_text(digest)
    work = tmp_path_factory.mktemp("window")
    from opd_core.meshio import load_mesh

    mesh = load_mesh(harness.DATA / "suzanne.ply")
    npz = work / "suzanne.npz"
    np.savez(npz, vertices=mesh.vertices, faces=mesh.faces)
    blend = work / "scene.blend"
    proc = harness.run([harness.blender_34(), "-b", "--python", str(harness.SCRIPTS / "b34_scene.py"), "--",
                        str(npz), str(blend)], env, timeout=300)
    harness.result_of(proc, "making the test .blend in Blender 3.4")

    # Blender's temporary folder is this test's: a crashed bake's folder in it must go at the
    # next bake, a running bake's (this process holds its lock) must stay
    tmp = work / "tmp"
    tmp.mkdir()
    workdirs = harness.addon_module("workdirs")
    live = workdirs.make(tmp)
    stale = workdirs.make(tmp)
    stale._owner.close()  # what a crash does: the lock goes with the process
    stale._owner = None
    shutil.rmtree(ARTIFACTS, ignore_errors=True)
    ARTIFACTS.mkdir(parents=True)
    result = work / "result.json"
    xvfb, display = _xvfb()
    t = time.perf_counter()
    try:
        env.update(DISPLAY=display, TMPDIR=str(tmp), OPD_GRAB_PYTHON=sys.executable,
                   OPD_TEST_STALE_DIR=str(stale.path), OPD_TEST_LIVE_DIR=str(live.path))
        proc = harness.run([harness.blender_34(), "--enable-event-simulate", str(blend), "--python",
                            str(harness.SCRIPTS / "window_session.py"), "--", str(result), str(ARTIFACTS)],
                           env, timeout=600)
    finally:
        xvfb.terminate()
        xvfb.wait(timeout=30)
        live.remove()
    (ARTIFACTS / "blender-stdout.txt").write_text(proc.stdout + "\n--- stderr\n" + proc.stderr)
    if not result.is_file():
        raise AssertionError(f"the window session wrote no result (exit {proc.returncode})\n"
                             f"{proc.stdout[-5000:]}\n--- stderr\n{proc.stderr[-3000:]}")
    data = json.loads(result.read_text())
    data["wall_s"] = time.perf_counter() - t
    data["returncode"] = proc.returncode
    (ARTIFACTS / "result.json").write_text(json.dumps(data, indent=1))
    return data


def _assert(session, name):
    broken = session["checks"].get("session")
    assert broken is None, f"the session stopped:\n{broken['detail']}"
    got = session["checks"].get(name)
    assert got is not None, f"check {name!r} did not run; ran: {sorted(session['checks'])}"
    assert got["ok"], f"{name} failed:\n{got['detail']}\nlog:\n" + "\n".join(session["log"][-30:])


@pytest.mark.parametrize("name", [
    "generate_is_modal_and_shows_the_preview",
    "bake_is_modal_with_phases_and_progress",
    "frames_per_second_excludes_the_compile",
    "stale_bake_folders_are_cleaned_and_live_ones_kept",
    "preview_follows_the_bake",
    "undo_and_redo_the_bake",
    "esc_cancels_a_bake_and_changes_nothing",
    "free_bake_removes_the_bake",
    "quality_report_is_modal",
    "a_collider_gets_collision_only",
])
def test_window(session, name):
    _assert(session, name)


def test_blender_exits_cleanly(session):
    assert session["returncode"] == 0, f"Blender exited with {session['returncode']} (a crash?)"


def test_screenshots_were_taken(session):
    shots = [Path(p) for p in session["screenshots"]]
    names = {p.name for p in shots}
    for step in ("01_start", "02_generating", "03_generated", "04_baking", "05_baked_last_frame", "07_freed",
                 "08_sidebar"):
        for part in ("panel", "viewport", "statusbar", "window"):
            assert f"{step}_{part}.png" in names, f"no {step}_{part}.png in {sorted(names)}"
    assert all(p.is_file() and p.stat().st_size > 1000 for p in shots), [p for p in shots if not p.is_file()]
