"""Command line: ``python -m opd_core {generate,bench-step,bake,report} ...``.

A user error (:class:`~opd_core.errors.OPDError`) prints one line ``error: ...`` on stderr and
exits with status 2; the stability guard (:class:`~opd_core.errors.StabilityError`) exits with 3.
Anything else is a bug in OPD and shows its traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

from . import __version__
from .errors import OPDError, StabilityError

#: subcommand name → module in :mod:`opd_core.commands`
COMMANDS = {
    "generate": "generate",
    "bench-step": "bench_step",
    "bake": "bake",
    "report": "report",
}


class _Parser(argparse.ArgumentParser):
    """argparse that reports bad arguments as ``error: ...`` with status 2, like OPDError."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"error: {self.prog}: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m opd_core", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"opd_core {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, module_name in COMMANDS.items():
        try:
            module = importlib.import_module(f"opd_core.commands.{module_name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"opd_core.commands.{module_name}":
                raise
            continue
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args))
    except StabilityError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 3
    except OPDError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("error: interrupted\n")
        return 130
