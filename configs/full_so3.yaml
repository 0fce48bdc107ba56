# EquiGraspFlow, full point cloud, train augmentation "so3" (paper defaults).
# Data: the built-in benchmark (src/equigrasp/assets/benchmark_v1). For ACRONYM set
#   data.source: acronym and data.acronym.{grasps_dir, mesh_root, split_file}.
# Shipped as `paper_so3` (card: src/equigrasp/assets/models/paper_so3/config.json),
#   2650 steps in 2 stages (docs/TRAINING.md).
name: full_so3
seed: 0
model: {}            # the paper's architecture (EquiGraspFlowConfig defaults, guidance drop 0.2)
data:
  source: benchmark
  root: null         # null = src/equigrasp/assets/benchmark_v1
  cloud: full
  augmentation: so3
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
