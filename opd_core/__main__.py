"""``python -m opd_core ...``: see :mod:`opd_core.cli`."""

import sys

from .cli import main

sys.exit(main())
