"""opd_core must run without Blender: no module of it may import bpy, bmesh or mathutils."""

import ast
from pathlib import Path

import opd_core

FORBIDDEN = {"bpy", "bmesh", "mathutils", "bpy_extras", "gpu", "blf"}


def _imported_roots(source: str) -> set[str]:
    roots: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            roots.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots.add(node.module.split(".")[0])
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) in {
            "import_module",
            "__import__",
        }:
            if node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
                roots.add(node.args[0].value.split(".")[0])
    return roots


def test_core_sources_never_import_blender():
    root = Path(opd_core.__file__).parent
    sources = sorted(root.rglob("*.py"))
    assert len(sources) >= 5, f"expected the opd_core sources under {root}"
    offenders = {
        str(path.relative_to(root)): sorted(_imported_roots(path.read_text()) & FORBIDDEN)
        for path in sources
    }
    offenders = {k: v for k, v in offenders.items() if v}
    assert not offenders, f"opd_core imports Blender modules: {offenders}"


def test_checker_catches_an_import():
    assert _imported_roots("import bpy\nfrom mathutils import Vector\n") >= {"bpy", "mathutils"}
    assert "bmesh" in _imported_roots("import importlib\nimportlib.import_module('bmesh.ops')\n")


def test_modules_the_addon_imports_before_numpy_need_no_numpy():
    """Debian's Blender 3.4 has no numpy until the add-on unpacks it; it registers its properties
    (opd_core.defaults) and reports a missing numpy (opd_core.errors) before that."""
    import subprocess
    import sys

    code = ("import sys; sys.modules['numpy'] = None\n"  # any numpy import now raises ImportError
            "import opd_core.defaults, opd_core.errors, opd_core.filenames\n"
            "print(opd_core.defaults.SUBSTEPS, opd_core.filenames.safe_file_name('a b'))\n")
    root = Path(opd_core.__file__).parent.parent
    proc = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=60,
                          env={"PYTHONPATH": str(root), "PATH": ""})
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["12", "a_b"]
