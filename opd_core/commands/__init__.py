"""One module per ``python -m opd_core`` subcommand.

Each module defines ``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``.
The modules import their heavy dependencies inside ``run`` so ``--help`` stays instant.
"""
