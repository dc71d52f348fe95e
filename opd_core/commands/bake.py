"""``python -m opd_core bake SCENE.toml -o OUTDIR``: bake a scene file to PC2 caches.

Exit status: 0 done; 2 user error (one ``error: ...`` line); 3 the stability guard stopped the
bake (the frames before it are kept and the summary names the frame); 130 interrupted (Ctrl-C
stops at the next frame boundary and leaves the output folder as it was).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path
from typing import TextIO

HELP = "bake a TOML scene to PC2 point caches, particles.npz and bake.json"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", type=Path, help="scene file (.toml)")
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="OUTDIR",
                        help="output folder (created if needed)")
    parser.add_argument("--frames", type=int, metavar="N", help="frames to bake (overrides the scene)")
    parser.add_argument("--substeps", type=int, metavar="S", help="substeps per frame (overrides the scene)")
    parser.add_argument("--iterations", type=int, metavar="I", help="solver iterations per substep")
    parser.add_argument("--skinning", choices=("lbs", "dqs"), help="skinning method (overrides the scene)")
    parser.add_argument("--checkpoint-every", type=int, default=25, metavar="N",
                        help="save the solver state every N frames for --resume (0: never; default 25)")
    parser.add_argument("--resume", action="store_true",
                        help="continue an interrupted bake from its last checkpoint in OUTDIR")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress output, only the summary")


def _duration(seconds: float) -> str:
    if seconds != seconds or seconds == float("inf"):
        return "--:--"
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


class Progress:
    """A bar on a terminal, plain lines (at most one a second) otherwise."""

    def __init__(self, stream: TextIO, quiet: bool = False) -> None:
        self.stream = stream
        self.tty = bool(getattr(stream, "isatty", lambda: False)()) and not quiet
        self.quiet = quiet
        self._last = 0.0
        self._open_bar = False

    def log(self, message: str) -> None:
        if self.quiet:
            return
        self.end_bar()
        self.stream.write(message + "\n")
        self.stream.flush()

    def __call__(self, done: int, total: int, elapsed: float, remaining: float) -> None:
        if self.quiet:
            return
        rate = done / elapsed if elapsed > 0 else 0.0
        if self.tty:
            width = 30
            fill = int(width * done / max(total, 1))
            bar = "#" * fill + "-" * (width - fill)
            self.stream.write(
                f"\r[{bar}] {done}/{total} frames  {rate:5.1f} frames/s  "
                f"elapsed {_duration(elapsed)}  left {_duration(remaining)} "
            )
            self.stream.flush()
            self._open_bar = True
            if done >= total:
                self.end_bar()
            return
        now = time.monotonic()
        if done >= total or done <= 1 or now - self._last >= 1.0:
            self._last = now
            self.stream.write(
                f"frame {done}/{total}  {rate:.1f} frames/s  elapsed {elapsed:.1f} s  left {remaining:.1f} s\n"
            )
            self.stream.flush()

    def end_bar(self) -> None:
        if self._open_bar:
            self.stream.write("\n")
            self.stream.flush()
            self._open_bar = False


def run(args: argparse.Namespace) -> int:
    from ..bake import bake
    from ..errors import BakeCancelled, InputError
    from ..scene import Scene

    if args.checkpoint_every < 0:
        raise InputError(f"--checkpoint-every {args.checkpoint_every} must be >= 0 (0 = no checkpoints)")
    scene = Scene.load(args.scene).with_overrides(
        frames=args.frames, substeps=args.substeps, iterations=args.iterations, skinning=args.skinning
    )
    progress = Progress(sys.stderr if sys.stderr.isatty() else sys.stdout, quiet=args.quiet)

    interrupted = {"flag": False}

    def on_sigint(signum, frame):  # first Ctrl-C: stop at the next frame; second: hard stop
        if interrupted["flag"]:
            raise KeyboardInterrupt
        interrupted["flag"] = True

    previous = signal.getsignal(signal.SIGINT)
    try:
        signal.signal(signal.SIGINT, on_sigint)
    except ValueError:  # not the main thread
        previous = None
    try:
        result = bake(
            scene, args.output, progress=progress, cancel=lambda: interrupted["flag"],
            checkpoint_every=args.checkpoint_every, resume=args.resume, log=progress.log,
        )
    except BakeCancelled as exc:
        progress.end_bar()
        sys.stderr.write(f"error: interrupted: {exc}\n")
        if (Path(args.output) / ".opd_bake" / "checkpoint.json").is_file():
            sys.stderr.write("  run again with --resume to continue from the last checkpoint\n")
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    progress.end_bar()
    try:
        _summary(args, result, sys.stdout)
    except BrokenPipeError:  # `... | head`: the bake is done; stop writing quietly
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    if result.guard is not None:
        g = result.guard
        sys.stderr.write(
            f"error: the stability guard stopped the bake at frame {g.frame}: {g}\n"
            f"  the {result.frames_done} frames before it were kept in {args.output}\n"
        )
        return 3
    return 0


def _summary(args: argparse.Namespace, result, out: TextIO) -> None:
    t = result.totals
    status = "baked" if result.guard is None else (
        f"the stability guard stopped at frame {result.guard.frame}; kept")
    resumed = f", resumed at frame {result.resumed_from}" if result.resumed_from else ""
    out.write(
        f"{status} {result.frames_done}/{result.frames_requested} frames of {args.scene} in "
        f"{result.wall_time:.1f} s (generate {t.get('generate_s', 0.0):.1f} s, compile "
        f"{t.get('compile_s', 0.0):.1f} s, {t.get('frames_per_s', 0.0):.1f} frames/s{resumed})\n"
    )
    for name, path in result.pc2_paths.items():
        out.write(f"  {name}: {path}\n")
    out.write(f"  particles: {result.particles_npz}\n  report: {result.bake_json}\n")
    out.write(
        f"  max speed {t.get('max_speed', 0.0):.3g} m/s, deepest penetration "
        f"{t.get('max_penetration', 0.0):.3g} m, guard events {t.get('guard_events', 0)}\n"
    )
    if result.warnings:
        out.write(f"  warnings ({len(result.warnings)}):\n")
        for w in result.warnings:
            out.write(f"    {w}\n")
    else:
        out.write("  warnings: none\n")
    out.flush()
