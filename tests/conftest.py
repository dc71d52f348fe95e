"""Suite-wide settings: every kernel launch checks that its call site keeps its argument types
(opd_core.jit.Launcher skips numba's typing after the first call; here it verifies it)."""

import os

os.environ.setdefault("OPD_CHECK_KERNEL_TYPES", "1")
