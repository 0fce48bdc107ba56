#!/usr/bin/env bash
# The README's results table: `equigrasp evaluate` on the shipped models, test split of the
# built-in benchmark, OBJECTS test objects per category (default 5), two jobs at a time
# (one per core). Writes JSON + Markdown + PNG per experiment into OUT (default docs/results).
# Usage: benchmarks/evaluate_shipped.sh [OUT]   (env: OBJECTS, FIXTURES, PY)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
OUT=${1:-docs/results}
N=${OBJECTS:-5}
M=${MODELS:-src/equigrasp/assets/models}
FIXTURES=${FIXTURES:-../shared/fixtures}
# Every model on benchmark v1's test split, also those trained on v2 (whose config says
# data.root: v2), so that all rows are scored against the same labels.
EV=("$PY" -m equigrasp.cli evaluate --threads 1 --no-progress --objects "$N" --set data.root=v1)
mkdir -p "$OUT"

"${EV[@]}" --model $M/full_so3 --experiment average --references --label "full, so3" \
  --out "$OUT/full_so3" > "$OUT/full_so3_average.log" 2>&1 &
"${EV[@]}" --model $M/full_none --experiment average --label "full, none" \
  --out "$OUT/full_none" > "$OUT/full_none_average.log" 2>&1 &
wait
"${EV[@]}" --model $M/partial_none --experiment partial --label "partial, none" \
  --out "$OUT/partial_none" > "$OUT/partial_none_partial.log" 2>&1 &
"${EV[@]}" --model $M/full_so3 --experiment consistency --label "full, so3" \
  --out "$OUT/full_so3" > "$OUT/full_so3_consistency.log" 2>&1 &
wait
"${EV[@]}" --model $M/full_none --experiment consistency --label "full, none" \
  --out "$OUT/full_none" > "$OUT/full_none_consistency.log" 2>&1 &
if [ -d "$M/full_so3_moments" ]; then
  "${EV[@]}" --model $M/full_so3_moments --experiment average --references --label "full, so3, moments" \
    --out "$OUT/full_so3_moments" > "$OUT/full_so3_moments_average.log" 2>&1 &
fi
acronym_mug() {  # MODEL FOLDER LABEL: the real ACRONYM mug (not in training), 3 rotations
  PY="$PY" FIXTURES="$FIXTURES" benchmarks/evaluate_acronym_mug.sh "$1" "$OUT/$2" "$3"
}
if [ -d "$FIXTURES/acronym/grasps" ]; then
  acronym_mug $M/full_so3 acronym_mug "full, so3" &
fi
wait
if [ -d "$M/full_so3_moments" ]; then
  "${EV[@]}" --model $M/full_so3_moments --experiment consistency --label "full, so3, moments" \
    --out "$OUT/full_so3_moments" > "$OUT/full_so3_moments_consistency.log" 2>&1 &
  if [ -d "$FIXTURES/acronym/grasps" ]; then
    acronym_mug $M/full_so3_moments acronym_mug_moments "full, so3, moments" &
  fi
fi
wait
if [ -d "$M/full_none_moments" ]; then
  "${EV[@]}" --model $M/full_none_moments --experiment average --label "full, none, moments" \
    --out "$OUT/full_none_moments" > "$OUT/full_none_moments_average.log" 2>&1 &
fi
if [ -d "$M/partial_none_moments" ]; then
  "${EV[@]}" --model $M/partial_none_moments --experiment partial --label "partial, none, moments" \
    --out "$OUT/partial_none_moments" > "$OUT/partial_none_moments_partial.log" 2>&1 &
fi
wait
# timing alone (nothing else running), 2 threads
"$PY" -m equigrasp.cli evaluate --model $M/full_so3 --experiment timing --threads 2 \
  --no-progress --label "full, so3" --out "$OUT/full_so3" > "$OUT/full_so3_timing.log" 2>&1
cat "$OUT"/*/*.md
