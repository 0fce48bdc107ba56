# EquiGraspFlow + moment channels (M R_k, M x; see equigrasp.core.vn.VelocityField), partial cloud, no augmentation.
# Data: the built-in benchmark (src/equigrasp/assets/benchmark_v1). For ACRONYM set
#   data.source: acronym and data.acronym.{grasps_dir, mesh_root, split_file}.
# Shipped as `partial` (card: src/equigrasp/assets/models/partial/config.json),
#   fine-tuned with this config from the full-cloud model `full` (steps and commands: docs/TRAINING.md).
name: partial_none_moments
seed: 0
model:              # the paper's architecture plus moment channels (not in the paper; README)
  moment_channels: true
data:
  source: benchmark
  root: null         # null = src/equigrasp/assets/benchmark_v1
  cloud: partial
  augmentation: none
train:
  steps: 100000
  batch_clouds: 4
  grasps_per_cloud: 1000
  lr: 1.0e-4
  weight_decay: 1.0e-5
  checkpoint_every: 500
  log_every: 10
val:
  every: 1000
  objects: 8
  rotations: 1
  grasps: 50
  ode_steps: 20
  guidance: 2.0
