#!/usr/bin/env bash
# Set up OPD and run the main job on the bundled default mesh (the Stanford bunny).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export NUMBA_CACHE_DIR="${NUMBA_CACHE_DIR:-$PWD/.cache/numba}"
mkdir -p out
python3 -m opd_core generate tests/data/bunny.ply -o out/bunny_graph.npz --preview out/bunny_graph.ply
