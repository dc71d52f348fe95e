"""``mypy`` over the add-on with the ``fake-bpy-module`` stubs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_mypy_blender_addon():
    proc = subprocess.run(
        [sys.executable, "-m", "mypy", "--no-error-summary", "--cache-dir", str(ROOT / ".cache" / "mypy"),
         "blender_addon", "build.py"],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, f"mypy found problems (needs fake-bpy-module):\n{proc.stdout}\n{proc.stderr}"
