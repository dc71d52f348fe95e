#!/usr/bin/env bash
# Set up everything OPD needs on a fresh machine that has only Python 3.11, pip and apt.
#
#   scripts/setup.sh            core + tests: numpy<2, numba, scipy, trimesh, pytest, ...
#   scripts/setup.sh --blender  also the real Blender: the bpy 5.0.1 module from the package
#                               index and Debian's blender 3.4.1 binary with numba for its Python
#
# Idempotent: a second run only checks what is there.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}

"$PY" -m pip install --quiet --disable-pip-version-check -e ".[test]"

if [ "${1:-}" = "--blender" ]; then
    # bpy 5.0.1 is built against numpy 1.x; keep numpy < 2 pinned while installing it.
    "$PY" -m pip install --quiet --disable-pip-version-check "bpy==5.0.1" "numpy<2"
    if ! command -v blender >/dev/null 2>&1; then
        export DEBIAN_FRONTEND=noninteractive
        apt-get update -qq
        apt-get install -y -qq blender >/dev/null
    fi
    # Debian's Blender runs its own Python 3.11 with no numpy and no numba: give it both in a
    # folder of ours; tests put it on that Blender's path.
    BLENDER_SITE=.deps/blender-site
    if [ ! -d "$BLENDER_SITE/numba" ]; then
        /usr/bin/python3.11 -m pip --version >/dev/null 2>&1 || {
            apt-get install -y -qq python3-pip >/dev/null
        }
        "$PY" -m pip install --quiet --disable-pip-version-check --target "$BLENDER_SITE" \
            --python-version 3.11 --only-binary=:all: "numba" "numpy<2"
    fi
fi
