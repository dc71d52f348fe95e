"""``python -m tools.gallery -o OUTDIR [--only NAME ...] [--pictures DIR]``: bake and draw the
seed's experiments (run from the repository root).

Bad arguments exit with status 2, as does an :class:`~opd_core.errors.OPDError` (one line
``error: ...`` on stderr), like ``python -m opd_core``.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Sequence

from opd_core.errors import OPDError

from . import render_gallery
from .scenes import SCENES


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m tools.gallery",
        description="bake the seed's experiments (examples/seed/) and draw a picture of each")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR",
                   help="folder for the bakes, the pictures (NAME.png) and gallery.json")
    p.add_argument("--only", nargs="+", metavar="NAME", default=None, choices=list(SCENES),
                   help=f"render only these scenes (of: {', '.join(SCENES)})")
    p.add_argument("--pictures", metavar="DIR", default=None,
                   help="write the pictures here instead of OUTDIR (e.g. docs/gallery)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        results = render_gallery(args.output, only=args.only, picture_dir=args.pictures,
                                 log=lambda msg: print(msg, flush=True))
    except OPDError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    for name, r in results.items():
        print(f"{name}: {json.dumps(r['numbers'], default=float)[:400]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
