#!/usr/bin/env bash
# The six models of the side-by-side comparison, trained on one benchmark at the step budgets
# of the shipped ones (docs/TRAINING.md): the paper architecture (1450 + 1200 steps, the
# shipped schedule), 6-DOF GraspNet (700 steps) and PoiNt-SE(3)-DiF (3000 steps), each with
# SO(3) augmentation and without. Started again, every run resumes from its last checkpoint
# and finished runs are skipped. Prints the `equigrasp evaluate --compare` command at the end.
#
# Usage: scripts/train_comparison.sh ROOT OUT   e.g. scripts/train_comparison.sh v5 runs/v5
# env:   PY (default .venv/bin/python), THREADS (default 2), DEVICE (default auto: CUDA when
#        there is one), BASELINE_PRECISION (default full; bf16 pays only with AMX or a GPU:
#        docs/speed.md)
set -euo pipefail
cd "$(dirname "$0")/.."
if [ $# -ne 2 ]; then
  echo "usage: scripts/train_comparison.sh ROOT OUT (ROOT: v1..v5 or a benchmark folder)" >&2
  exit 2
fi
PY=${PY:-.venv/bin/python}
ROOT=$1
OUT=$2
BP=${BASELINE_PRECISION:-full}
COMMON="data.root=$ROOT train.device=${DEVICE:-auto} train.threads=${THREADS:-2} train.tensorboard=false"
SCHED="train.warmup_steps=50 train.lr_schedule=cosine train.lr_min=2e-5 train.checkpoint_every=100 train.log_every=10 val.every=200"

train() {  # RUN CONFIG OVERRIDES...: a new run, or the rest of RUN when it holds a state
  local run=$1 cfg=$2
  shift 2
  if [ -f "$run/state.safetensors" ]; then
    "$PY" -m equigrasp.cli train --out "$run" --resume --no-progress
  else
    # shellcheck disable=SC2086  # COMMON holds several overrides
    "$PY" -m equigrasp.cli train --config "$cfg" --out "$run" --no-progress --set $COMMON "$@"
  fi
}

mkdir -p "$OUT"
for aug in so3 none; do
  # shellcheck disable=SC2086  # SCHED holds several overrides
  train "$OUT/paper_${aug}_1" "configs/full_$aug.yaml" $SCHED train.lr=2e-3 train.steps=1450
  # shellcheck disable=SC2086
  train "$OUT/paper_${aug}_2" "configs/full_$aug.yaml" $SCHED train.lr=1e-3 train.steps=1200 \
    "train.init_from=$OUT/paper_${aug}_1/latest"
  train "$OUT/graspnet_$aug" "configs/graspnet_$aug.yaml" train.steps=700 \
    train.checkpoint_every=50 val.every=350 "train.precision=$BP"
  train "$OUT/se3dif_$aug" "configs/se3dif_$aug.yaml" train.steps=3000 \
    train.checkpoint_every=200 val.every=1500 "train.precision=$BP"
done

echo "trained; compare them with:"
echo "  equigrasp evaluate --compare ours=$OUT/paper_so3_2/latest ours_noaug=$OUT/paper_none_2/latest" \
  "gn=$OUT/graspnet_so3/latest gn_noaug=$OUT/graspnet_none/latest" \
  "dif=$OUT/se3dif_so3/latest dif_noaug=$OUT/se3dif_none/latest" \
  "--set data.root=$ROOT --objects 5 --out eval/compare_$ROOT"
