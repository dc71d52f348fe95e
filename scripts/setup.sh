#!/usr/bin/env bash
# Set up everything OPD needs on a fresh machine that has only Python 3.11, pip and apt.
#
#   scripts/setup.sh            core + tests: numpy<2, numba, scipy, trimesh, pytest, mypy,
#                               fake-bpy-module, ...  (pip install -e .[test])
#   scripts/setup.sh --blender  also the real Blender: the bpy 5.0.1 module from the package
#                               index, Debian's blender 3.4.1 binary and Xvfb (apt; the window
#                               test runs that Blender on a virtual display), and numba + numpy +
#                               scipy for that Blender's own Python in .deps/blender-site
#
# Debian's Blender runs the system Python (3.11 on bookworm) and ships no numpy. The installed
# OPD legacy add-on unpacks its own bundled wheels, so the tests do not need .deps/blender-site;
# it is there to run the add-on straight from this checkout:
#
#   PYTHONPATH=$PWD/.deps/blender-site:$PWD blender -b --python-expr \
#       "import blender_addon; blender_addon.register()"
#
# (Debian's build honours PYTHONPATH; official Blender builds need --python-use-system-env.)
# Idempotent: a second run only checks what is there. Everything comes from PyPI and apt.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
PIP=("$PY" -m pip install --quiet --disable-pip-version-check)

"${PIP[@]}" -e ".[test]"

if [ "${1:-}" = "--blender" ]; then
    # bpy 5.0.1 is built against numpy 1.x; keep numpy < 2 pinned while installing it.
    "$PY" -c "import bpy" >/dev/null 2>&1 || "${PIP[@]}" "bpy==5.0.1" "numpy<2"
    APT_NEEDED=()
    command -v blender >/dev/null 2>&1 || APT_NEEDED+=(blender)
    command -v Xvfb >/dev/null 2>&1 || APT_NEEDED+=(xvfb)
    if [ "${#APT_NEEDED[@]}" -gt 0 ]; then
        SUDO=""
        [ "$(id -u)" -ne 0 ] && SUDO="sudo"
        export DEBIAN_FRONTEND=noninteractive
        $SUDO apt-get update -qq
        $SUDO apt-get install -y -qq "${APT_NEEDED[@]}" >/dev/null
    fi
    # the window test grabs the virtual display with Pillow (a dependency of matplotlib)
    "$PY" -c "from PIL import ImageGrab" >/dev/null 2>&1 || "${PIP[@]}" pillow
    # The Python version Debian's Blender runs (its numba/numpy wheels must match it).
    BPY_VER=$(blender -b --factory-startup --python-expr \
        "import sys; print('OPD-PYVER %d.%d' % sys.version_info[:2])" 2>/dev/null | sed -n 's/^OPD-PYVER //p')
    if [ -z "$BPY_VER" ]; then
        echo "error: could not run 'blender -b' to find its Python version" >&2
        exit 1
    fi
    BLENDER_SITE=.deps/blender-site
    STAMP="$BLENDER_SITE/.opd-py$BPY_VER"
    if [ ! -f "$STAMP" ]; then
        rm -rf "$BLENDER_SITE"
        "$PY" -m pip install --quiet --disable-pip-version-check --target "$BLENDER_SITE" \
            --python-version "$BPY_VER" --only-binary=:all: "numba" "numpy<2" "scipy"
        touch "$STAMP"
    fi
    # Check that this Blender really loads them from that folder.
    if ! PYTHONPATH="$PWD/$BLENDER_SITE" blender -b --factory-startup --python-expr \
        "import numpy, numba, scipy; print('OPD-DEPS-OK', numpy.__version__, numba.__version__)" 2>&1 \
        | grep -q "^OPD-DEPS-OK"; then
        echo "error: Debian's blender cannot import numpy/numba from $BLENDER_SITE" >&2
        exit 1
    fi
fi
