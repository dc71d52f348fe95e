"""Bake folders in the temp directory (blender_addon/workdirs.py), without Blender: a crashed
bake's folder goes at the next bake; a running bake's folder and anything not OPD's stay."""

from __future__ import annotations

import os
import subprocess
import sys
import time

from blender_scripts import harness

workdirs = harness.addon_module("workdirs")


def _crashed(parent):
    """A folder as a Blender that crashed mid-bake leaves it: owner file, no lock, half a bake."""
    work = workdirs.make(parent)
    (work.path / ".opd_bake").mkdir()
    (work.path / ".opd_bake" / "x.f64").write_bytes(b"\0" * 64)
    work._owner.close()  # the lock dies with the process
    work._owner = None
    return work.path


def test_a_crashed_bakes_folder_is_removed(tmp_path):
    stale = _crashed(tmp_path)
    assert workdirs.clean_stale(tmp_path) == [stale]
    assert not stale.exists()


def test_a_running_bakes_folder_stays_even_in_another_process(tmp_path):
    mine = workdirs.make(tmp_path)
    code = ("import sys, time; sys.path.insert(0, sys.argv[1]); from blender_scripts import harness; "
            "w = harness.addon_module('workdirs').make(sys.argv[2]); print(w.path, flush=True); time.sleep(60)")
    other = subprocess.Popen([sys.executable, "-c", code, str(harness.ROOT / "tests"), str(tmp_path)],
                             stdout=subprocess.PIPE, text=True)
    try:
        theirs = other.stdout.readline().strip()
        assert theirs, "the other process made no folder"
        assert workdirs.clean_stale(tmp_path) == []
        assert mine.path.is_dir() and os.path.isdir(theirs)
    finally:
        other.kill()
        other.wait()
    # once that process is gone (killed, like a crash) its folder is stale
    assert [str(p) for p in workdirs.clean_stale(tmp_path)] == [theirs]
    assert mine.path.is_dir()
    mine.remove()
    assert not mine.path.exists()


def test_only_opd_folders_are_touched(tmp_path):
    foreign = tmp_path / "opd_bake_someone_elses"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("not a bake")
    old = time.time() - 3 * 24 * 3600
    os.utime(foreign / "notes.txt", (old, old))
    other_name = tmp_path / "my_bake_folder"
    other_name.mkdir()
    assert workdirs.clean_stale(tmp_path) == []
    assert foreign.is_dir() and other_name.is_dir()


def test_an_old_folder_without_owner_file_goes_only_when_it_is_all_bake_files_and_a_day_old(tmp_path):
    legacy = tmp_path / "opd_bake_abc123"
    (legacy / ".opd_bake").mkdir(parents=True)
    files = [legacy / "Suzanne.pc2", legacy / ".opd_bake" / "x.f64"]
    for f in files:
        f.write_bytes(b"\0" * 16)
    assert workdirs.clean_stale(tmp_path) == []  # written to just now: it may be running
    old = time.time() - 2 * workdirs.ABANDONED_AFTER_S
    for p in files + [legacy / ".opd_bake", legacy]:
        os.utime(p, (old, old))
    assert workdirs.clean_stale(tmp_path) == [legacy]


def test_a_missing_temp_directory_is_not_an_error(tmp_path):
    assert workdirs.clean_stale(tmp_path / "gone") == []
