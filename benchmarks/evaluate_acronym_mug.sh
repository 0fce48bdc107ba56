#!/usr/bin/env bash
# The real ACRONYM mug of ../shared/fixtures (not in training): `equigrasp evaluate --experiment
# average` (3 rotations) with a one-object split file. Writes average.{json,md,png,log} and
# split.json into DIR. Used by evaluate_shipped.sh.
# Usage: benchmarks/evaluate_acronym_mug.sh MODEL DIR LABEL   (env: FIXTURES, PY)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
FIXTURES=${FIXTURES:-../shared/fixtures}
G=$(cd "$FIXTURES/acronym/grasps" && pwd)
STEM=$(basename "$(ls "$G"/*.h5 | head -n 1)" .h5)
mkdir -p "$2"
printf '{"train": [], "val": [], "test": ["%s"]}\n' "$STEM" > "$2/split.json"
"$PY" -m equigrasp.cli evaluate --threads 1 --no-progress --objects 5 --model "$1" \
  --experiment average --label "$3" --out "$2" --set data.root=v1 data.source=acronym \
  "data.acronym.grasps_dir=$G" "data.acronym.split_file=$2/split.json" > "$2/average.log" 2>&1
