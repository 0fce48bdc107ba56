#!/usr/bin/env bash
# As run in session 11, before stage 8 was shipped ($M/full, then called full_so3_moments, was stage 7 then).
# Evaluate stage 8 as the shipped models are (v1 test split): a paired laptop+pencil check
# against stage 7 first, then seed 0 with references, seeds 1 and 2, ACRONYM mug, consistency,
# and v3's test pencils. Does not ship: copy runs/s8_model by hand if it is better.
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=.venv/bin/python
M=src/equigrasp/assets/models
S8=runs/s8_model
OUT=runs/eval_s8
$PY scripts/ship_model.py runs/s8 $M/full $S8
EV=("$PY" -m equigrasp.cli evaluate --threads 1 --no-progress --objects 5 --set data.root=v1)
mkdir -p $OUT
date
"${EV[@]}" --model $S8 --experiment average --label "stage 8, laptops and pencils" \
  --set 'data.categories=[laptop,pencil]' --out $OUT/lp_s8 > $OUT/lp_s8.log 2>&1 &
"${EV[@]}" --model $M/full --experiment average --label "stage 7, laptops and pencils" \
  --set 'data.categories=[laptop,pencil]' --out $OUT/lp_s7 > $OUT/lp_s7.log 2>&1 &
wait; date
"${EV[@]}" --model $S8 --experiment average --references --label "full, so3, moments" \
  --out $OUT/full_so3_moments > $OUT/full_so3_moments_average.log 2>&1 &
"${EV[@]}" --model $S8 --experiment average --label "stage 8" --seeds 1,2 \
  --out $OUT/seeds > $OUT/seeds.log 2>&1 &
wait; date
benchmarks/evaluate_acronym_mug.sh $S8 $OUT/acronym_mug_moments "full, so3, moments" &
"${EV[@]}" --model $S8 --experiment consistency --label "full, so3, moments" \
  --out $OUT/full_so3_moments > $OUT/full_so3_moments_consistency.log 2>&1 &
wait; date
"${EV[@]}" --model $S8 --experiment average --label "stage 8, v3 labels" --references \
  --out $OUT/pencil_v3_stage8 --set data.root=v3 'data.categories=[pencil]' > $OUT/pencil_v3_stage8.log 2>&1
date
$PY - <<'P'
import json
from pathlib import Path
from equigrasp.evaluate.report import combine_seeds, write_seeds_report
o = Path("runs/eval_s8")
res = {0: json.loads((o / "full_so3_moments/average.json").read_text())}
for s in (1, 2):
    res[s] = json.loads((o / f"seeds/seed{s}/average.json").read_text())
res[0].pop("references", None)
print(write_seeds_report(combine_seeds(res), o / "three_seeds", "stage 8")["md"].read_text())
P
