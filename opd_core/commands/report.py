"""``python -m opd_core report SCENE.toml -o OUTDIR [--frames N] [--tolerance 0.01]
[--max-seconds-per-frame S]``."""

from __future__ import annotations

import argparse
import sys
import time

from .. import defaults as D

HELP = "sweep substeps × iterations and report the error against run time"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", help="scene file (.toml)")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR",
                   help="folder for report.json, report.csv and report.png")
    p.add_argument("--frames", type=int, default=None, help="frames to simulate (default: the scene's)")
    p.add_argument("--tolerance", type=float, default=0.01,
                   help="acceptable RMS vertex error as a fraction of the bounding-box diagonal "
                        "(0.01 = 1 %%, the default)")
    p.add_argument("--max-substeps", type=int, default=16, help="largest substep count tested (default 16)")
    p.add_argument("--max-iterations", type=int, default=4, help="largest iteration count tested (default 4)")
    p.add_argument("--max-seconds-per-frame", type=float, default=D.REPORT_MAX_SECONDS_PER_FRAME,
                   metavar="S",
                   help="cost cap: when no swept setting is within the tolerance, the sweep goes on "
                        "(more substeps, more iterations) until one is or the next would take more "
                        "than S seconds per frame; none above it is recommended "
                        f"(default {D.REPORT_MAX_SECONDS_PER_FRAME:g})")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats per setting; the minimum is kept")
    p.add_argument("--workers", type=int, default=None, help="local worker processes (default: one per core)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run the sweep on an existing Dask cluster (tcp://host:port)")


def run(args: argparse.Namespace) -> int:
    from ..report import ReportSettings, format_table, run_report
    from ..scene import Scene
    from ..validate import positive

    tolerance = positive("--tolerance", args.tolerance, "fraction of the bounding-box diagonal")
    positive("--max-seconds-per-frame", args.max_seconds_per_frame, "seconds per frame",
             fix=f"give the longest bake time per frame you accept, such as {D.REPORT_MAX_SECONDS_PER_FRAME:g}")
    settings = ReportSettings(
        frames=args.frames, tolerance_pct=tolerance * 100.0, max_substeps=args.max_substeps,
        max_iterations=args.max_iterations, max_seconds_per_frame=args.max_seconds_per_frame,
        repeats=args.repeats, workers=args.workers, scheduler=args.scheduler,
    )
    scene = Scene.load(args.scene)
    t0 = time.perf_counter()
    result = run_report(scene, args.output, settings, progress=lambda msg: print(msg, flush=True))
    print(format_table(result))
    print(f"wrote {result.paths['json']}, {result.paths['csv']}, {result.paths['png']} "
          f"in {time.perf_counter() - t0:.1f} s")
    if not result.converged:
        sys.stderr.write("warning: the reference has not converged; the errors are not meaningful\n")
    return 0
