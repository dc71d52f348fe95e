"""What a wait shows (blender_addon/progress.py), without Blender: phase times against their
estimates, frames per second and time left from frame times only, and the measured estimates."""

from __future__ import annotations

import json
import math

import pytest

from blender_scripts import harness

progress = harness.addon_module("progress")


@pytest.mark.parametrize("seconds, text", [
    (0.0, "0 s"), (12.4, "12 s"), (59.4, "59 s"), (59.6, "1 min 00 s"), (125.0, "2 min 05 s"),
    (float("nan"), "?"), (-1.0, "?"), (float("inf"), "?"),
])
def test_format_seconds(seconds, text):
    assert progress.format_seconds(seconds) == text


def test_waited_counts_up_to_the_estimate_and_then_says_it_is_late():
    assert progress.waited(12.0, 30.0) == "12 s of ~30 s"
    assert progress.waited(41.0, 30.0) == "41 s (usually ~30 s)"  # never a negative "time left"
    assert progress.waited(12.0, None) == "12 s"
    assert progress.waited(1.0, 1.5) == "1 s"  # a short estimate is not worth comparing


def test_frame_clock_ignores_everything_before_the_first_frame():
    # the issue: 30 s of compile counted into the rate gave "frame 7/24, 0.1 frames/s, 12 s left"
    clock = progress.FrameClock(total=24)
    clock.tick(1, now=30.0)  # the initial frame, written after 30 s of set-up and compile
    assert math.isnan(clock.fps) and clock.text() == "Frame 1/24"
    for frame in range(2, 8):
        clock.tick(frame, now=30.0 + 0.25 * (frame - 1))
    assert clock.fps == pytest.approx(4.0)
    assert clock.remaining == pytest.approx(17 / 4.0)
    assert clock.text() == "Frame 7/24 · 4.0 fps · 4 s left"


def test_timings_estimate_is_the_median_of_recent_measurements(tmp_path):
    path = tmp_path / "timings.json"
    t = progress.Timings(path)
    assert t.compile_estimate(cached=False) == progress.DEFAULT_COMPILE_S["uncached"]
    assert t.compile_estimate(cached=True) == progress.DEFAULT_COMPILE_S["cached"]
    for seconds in (33.0, 165.0, 31.0):  # one compile slowed by an orbiting viewport
        t.record_compile(cached=False, seconds=seconds)
    again = progress.Timings(path)  # what the next Blender session reads
    assert again.compile_estimate(cached=False) == 33.0
    assert again.compile_estimate(cached=True) == progress.DEFAULT_COMPILE_S["cached"]
    for seconds in range(10):
        again.record_compile(cached=True, seconds=float(seconds))
    assert json.loads(path.read_text())["compile_cached_s"] == [5.0, 6.0, 7.0, 8.0, 9.0]


@pytest.mark.parametrize("content", ["not json", "[1, 2]", '{"compile_uncached_s": "soon"}',
                                     '{"compile_uncached_s": [NaN, -1, "x"]}'])
def test_a_broken_timings_file_gives_the_defaults(tmp_path, content):
    path = tmp_path / "timings.json"
    path.write_text(content)
    assert progress.Timings(path).compile_estimate(cached=False) == progress.DEFAULT_COMPILE_S["uncached"]


def test_an_unwritable_timings_file_loses_only_the_estimate(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    t = progress.Timings(blocker / "timings.json")  # its folder is a file: nothing can be saved
    t.record_compile(cached=False, seconds=12.0)
    assert t.compile_estimate(cached=False) == 12.0
