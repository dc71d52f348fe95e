#!/usr/bin/env bash
# Regenerate the quality reports of the example scenes in docs/reports/ (report.{json,csv,png}
# and the log of each), then the tables that quote them in README.md and docs/accuracy.md.
#
#   bash scripts/regenerate_reports.sh              # all five scenes
#   bash scripts/regenerate_reports.sh ramp duck    # only these (the tables are redone from all)
#
# About 14 minutes on 2 shared cores (docs/accuracy.md has each scene's time). Run it after any
# change to the solver, the generator or the skinning, then read the prose around the tables:
# the tables are rewritten, the sentences that quote numbers are not.
set -euo pipefail
cd "$(dirname "$0")/.."
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
export NUMBA_CACHE_DIR="${NUMBA_CACHE_DIR:-$PWD/.cache/numba}"
scenes=("$@")
if [ ${#scenes[@]} -eq 0 ]; then
    scenes=(ramp bunny_drop soft_on_rigid duck stack)
fi
for name in "${scenes[@]}"; do
    echo "== $name"
    # the sweep the docs quote: 24 frames, up to 16 substeps × 2 iterations, then the extension
    # (default tolerance 1 %, default cap --max-seconds-per-frame)
    python -m opd_core report "examples/$name.toml" -o "docs/reports/$name" \
        --frames 24 --max-substeps 16 --max-iterations 2 > "docs/reports/$name.log.tmp"
    mv "docs/reports/$name.log.tmp" "docs/reports/$name.log"
    tail -n 1 "docs/reports/$name.log"
done
python -m tools.report_tables docs/reports README.md docs/accuracy.md
