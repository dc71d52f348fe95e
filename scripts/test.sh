#!/usr/bin/env bash
# Set up what the tests need (including real Blender) and run the whole suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh --blender
export NUMBA_CACHE_DIR="${NUMBA_CACHE_DIR:-$PWD/.cache/numba}"
python3 -m pytest -q "$@"
