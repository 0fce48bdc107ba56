#!/usr/bin/env bash
# As run in sessions 9-10, before stage 7 was shipped (it starts from / compares with stage 6);
# the ACRONYM mug step has since moved into benchmarks/evaluate_acronym_mug.sh (same command).
# Evaluate stage 7 as the shipped models are (v1 test split), seeds 0, 1, 2, + ACRONYM mug.
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=.venv/bin/python
M=src/equigrasp/assets/models
S7=runs/s7_model
OUT=runs/eval_s7
$PY scripts/ship_model.py runs/s7 $M/full_so3_moments $S7
EV=("$PY" -m equigrasp.cli evaluate --threads 1 --no-progress --objects 5 --set data.root=v1)
mkdir -p $OUT
date
# first, a quick paired check on laptops (same draws for both models: same objects and seed)
for s in 0 1; do
  "${EV[@]}" --model $S7 --experiment average --seed $s --label "stage 7, laptops, seed $s" \
    --set 'data.categories=[laptop]' --out $OUT/laptop_s7_seed$s > $OUT/laptop_s7_seed$s.log 2>&1 &
  "${EV[@]}" --model $M/full_so3_moments --experiment average --seed $s --label "stage 6, laptops, seed $s" \
    --set 'data.categories=[laptop]' --out $OUT/laptop_s6_seed$s > $OUT/laptop_s6_seed$s.log 2>&1 &
  wait; date
done
"${EV[@]}" --model $S7 --experiment average --references --label "full, so3, moments" \
  --out $OUT/full_so3_moments > $OUT/full_so3_moments_average.log 2>&1 &
"${EV[@]}" --model $S7 --experiment average --label "stage 7, seed 1" --seed 1 \
  --out $OUT/seed1 > $OUT/seed1.log 2>&1 &
wait; date
benchmarks/evaluate_acronym_mug.sh $S7 $OUT/acronym_mug_moments "full, so3, moments" &
"${EV[@]}" --model $S7 --experiment consistency --label "full, so3, moments" \
  --out $OUT/full_so3_moments > $OUT/full_so3_moments_consistency.log 2>&1 &
wait; date
"${EV[@]}" --model $S7 --experiment average --label "stage 7, seed 2" --seed 2 \
  --out $OUT/seed2 > $OUT/seed2.log 2>&1 &
"${EV[@]}" --model $S7 --experiment average --label "stage 7, v2 labels" --out $OUT/pencil_v2_stage7 \
  --set data.root=v2 'data.categories=[pencil]' > $OUT/pencil_v2_stage7.log 2>&1 &
wait; date
