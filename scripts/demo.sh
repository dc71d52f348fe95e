#!/usr/bin/env bash
# The main job on a fresh machine: set everything up, bake the bundled bunny-drop scene with the
# core, build the Blender extension, install it into the bpy module, bake a demo scene there and
# save out/demo/demo.blend plus a PNG strip of baked frames (out/demo/demo_strip.png), then the
# jiggle demo: an armature-bent soft tower whose top lags and settles (out/demo/jiggle.blend and
# out/demo/jiggle.png, six frames at 960 x 540).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh --blender
export NUMBA_CACHE_DIR="${NUMBA_CACHE_DIR:-$PWD/.cache/numba}"
mkdir -p out
python3 -m opd_core bake examples/bunny_drop.toml -o out/bunny_drop
python3 build.py --out dist --legacy-python
python3 scripts/demo_blender.py dist/opd-*-linux_x64.zip out/demo
python3 scripts/demo_jiggle.py dist/opd-*-linux_x64.zip out/demo
echo "demo: out/bunny_drop/ (PC2 + bake.json), out/demo/demo.blend, out/demo/demo_strip.png," \
     "out/demo/jiggle.blend, out/demo/jiggle.png"
