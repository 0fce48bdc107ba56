#!/usr/bin/env bash
# Stage 4 for full_noaug (then called full_none_moments): recipe R4 on benchmark v1 from its shipped stage-3 weights,
# exactly as full (then full_so3_moments) had its stage 4, so that the none/so3 pair is matched again at
# 11150 steps. Rerun to resume from the last checkpoint.
set -euo pipefail
cd "$(dirname "$0")/../.."
R4="train.lr=5e-4 train.warmup_steps=50 train.lr_schedule=cosine train.lr_min=2e-5 \
 train.threads=2 val.every=500 train.checkpoint_every=100 train.log_every=10 train.steps=4500"
if [ -f runs/none_s4/state.safetensors ]; then
  exec .venv/bin/equigrasp train --out runs/none_s4 --resume --no-progress
fi
exec .venv/bin/equigrasp train --config configs/full_none_moments.yaml --out runs/none_s4 --no-progress \
  --set train.init_from=src/equigrasp/assets/models/full_noaug $R4
