#!/usr/bin/env bash
# Stage 8: full_so3_moments on benchmark v3 (pencils relabelled at 1 ms), recipe R4, from the
# shipped stage 7 (as run in sessions 10-11; the shipped model is stage 8 now). Rerun to resume
# from the last checkpoint.
set -euo pipefail
cd "$(dirname "$0")/../.."
R4="train.lr=5e-4 train.warmup_steps=50 train.lr_schedule=cosine train.lr_min=2e-5 \
 train.threads=2 val.every=500 train.checkpoint_every=100 train.log_every=10 train.steps=4500"
if [ -f runs/s8/state.safetensors ]; then
  exec .venv/bin/equigrasp train --out runs/s8 --resume --no-progress
fi
exec .venv/bin/equigrasp train --config configs/full_so3_moments.yaml --out runs/s8 --no-progress \
  --set train.init_from=src/equigrasp/assets/models/full_so3_moments data.root=v3 $R4
