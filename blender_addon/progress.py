"""What a wait shows: the phase, its time against an estimate from earlier runs, and for the
frames a rate and time left from frame times only.

A bake runs in phases (generating particles, skinning weights, compiling the solver, frames);
each phase says what it is doing and for how long. The compile is its own phase because it is
not frame work: counting it into frames/s once showed "frame 7/24, 0.1 frames/s, 12 s left".
Its estimate is what this machine measured last time (kept per user in ``timings.json``), for a
cached solver (loads in 1-2 s) or an uncached one (23-30 s to compile), never an "up to": on a
busy machine the same compile took 165 s, so past the estimate the text says so instead of
counting down below zero.

No ``bpy`` here; tested without Blender (tests/test_addon_progress.py).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

#: Estimates before this machine has measured anything (DESIGN.md: 23-30 s cold, 1-2 s warm).
DEFAULT_COMPILE_S = {"cached": 2.0, "uncached": 30.0}


def format_seconds(seconds: float) -> str:
    """``"12 s"``, ``"2 min 05 s"``, ``"?"`` for unknown."""
    if seconds is None or not math.isfinite(seconds) or seconds < 0:
        return "?"
    if seconds < 59.5:
        return f"{seconds:.0f} s"
    whole = int(round(seconds))
    return f"{whole // 60} min {whole % 60:02d} s"


#: Estimates below this many seconds are not worth a comparison: the elapsed time says enough.
SHORT_S = 3.0


def waited(elapsed: float, estimate: float | None) -> str:
    """Time spent in a phase against its estimate: ``"12 s of ~30 s"``, or past it
    ``"41 s (usually ~30 s)"``; just ``"12 s"`` without an estimate or with a short one."""
    if estimate is None or not math.isfinite(estimate) or estimate < SHORT_S:
        return format_seconds(elapsed)
    if elapsed <= estimate:
        return f"{format_seconds(elapsed)} of ~{format_seconds(estimate)}"
    return f"{format_seconds(elapsed)} (usually ~{format_seconds(estimate)})"


@dataclass
class FrameClock:
    """Frames per second and time left from the frames' own times.

    :meth:`tick` is called with each finished frame; the first call starts the clock (the
    initial frame is written before any step), so set-up and compile never enter the rate.
    """

    total: int
    first_frame: int = -1
    first_time: float = 0.0
    frame: int = 0
    time: float = 0.0

    def tick(self, frame: int, now: float) -> None:
        if self.first_frame < 0:
            self.first_frame, self.first_time = frame, now
        self.frame, self.time = frame, now

    @property
    def fps(self) -> float:
        """Frames per second over the frames stepped so far (NaN before two frames)."""
        frames = self.frame - self.first_frame
        span = self.time - self.first_time
        return frames / span if frames > 0 and span > 0 else float("nan")

    @property
    def remaining(self) -> float:
        rate = self.fps
        return (self.total - self.frame) / rate if rate > 0 else float("nan")

    def text(self) -> str:
        """``"Frame 7/48 · 4.4 fps · 9 s left"`` (rate and time left once they are known)."""
        parts = [f"Frame {self.frame}/{self.total}"]
        if math.isfinite(self.fps):
            parts.append(f"{self.fps:.1f} fps" if self.fps < 100 else f"{self.fps:.0f} fps")
            parts.append(f"{format_seconds(self.remaining)} left")
        return " · ".join(parts)


#: How many measurements of a phase are kept; the estimate is their median, so one compile
#: slowed by a busy machine (or an orbiting viewport) does not become the next estimate.
KEEP = 5


class Timings:
    """Measured phase times of this machine, kept in a small JSON file between sessions.

    Missing or unreadable files give the defaults: an estimate must never stop a bake.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            data = {}
        self.data: dict[str, list[float]] = {}
        for key, values in (data.items() if isinstance(data, dict) else []):
            if isinstance(values, list):
                kept = [float(v) for v in values if isinstance(v, (int, float)) and math.isfinite(v) and v >= 0]
                if kept:
                    self.data[key] = kept[-KEEP:]

    def compile_estimate(self, cached: bool) -> float:
        """Median of the last first-compiles of a session (cached or not) on this machine."""
        key = "cached" if cached else "uncached"
        values = sorted(self.data.get(f"compile_{key}_s", []))
        if not values:
            return DEFAULT_COMPILE_S[key]
        mid = len(values) // 2
        return values[mid] if len(values) % 2 else 0.5 * (values[mid - 1] + values[mid])

    def record_compile(self, cached: bool, seconds: float) -> None:
        """Keep a measured first compile of a session for the next estimates."""
        if math.isfinite(seconds) and seconds >= 0:
            key = f"compile_{'cached' if cached else 'uncached'}_s"
            self.data[key] = (self.data.get(key, []) + [float(seconds)])[-KEEP:]
            self._save()

    def _save(self) -> None:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.path.with_suffix(".tmp")
            tmp.write_text(json.dumps(self.data, indent=1, sort_keys=True), encoding="utf-8")
            os.replace(tmp, self.path)
        except OSError:  # a read-only profile only loses the estimate, never the bake
            pass
