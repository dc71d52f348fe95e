"""``python -m opd_core gallery -o OUTDIR [--only NAME ...]``: bake and draw the seed's experiments."""

from __future__ import annotations

import argparse
import json

HELP = "bake the seed's experiments (examples/seed/) and draw a picture of each"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..gallery import SCENES

    p.add_argument("-o", "--output", required=True, metavar="OUTDIR",
                   help="folder for the bakes, the pictures (NAME.png) and gallery.json")
    p.add_argument("--only", nargs="+", metavar="NAME", default=None,
                   help=f"render only these scenes (of: {', '.join(SCENES)})")
    p.add_argument("--pictures", metavar="DIR", default=None,
                   help="write the pictures here instead of OUTDIR (e.g. docs/gallery)")


def run(args: argparse.Namespace) -> int:
    from ..gallery import render_gallery

    results = render_gallery(args.output, only=args.only, picture_dir=args.pictures,
                             log=lambda msg: print(msg, flush=True))
    for name, r in results.items():
        print(f"{name}: {json.dumps(r['numbers'], default=float)[:400]}")
    return 0
