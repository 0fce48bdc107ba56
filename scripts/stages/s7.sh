#!/usr/bin/env bash
# As run in sessions 9-10, before stage 7 was shipped (it starts from / compares with stage 6).
# Stage 7: full_so3_moments on benchmark v2, recipe R4, from the shipped stage 6.
# Rerun to resume from the last checkpoint.
set -euo pipefail
cd "$(dirname "$0")/../.."
R4="train.lr=5e-4 train.warmup_steps=50 train.lr_schedule=cosine train.lr_min=2e-5 \
 train.threads=2 val.every=500 train.checkpoint_every=100 train.log_every=10 train.steps=4500"
if [ -f runs/s7/state.safetensors ]; then
  exec .venv/bin/equigrasp train --out runs/s7 --resume --no-progress
fi
exec .venv/bin/equigrasp train --config configs/full_so3_moments.yaml --out runs/s7 --no-progress \
  --set train.init_from=src/equigrasp/assets/models/full_so3_moments data.root=v2 $R4
