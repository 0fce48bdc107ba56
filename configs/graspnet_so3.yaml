# 6-DOF GraspNet's cVAE sampler (baseline), full point cloud, train augmentation "so3".
# Model: equigrasp.baselines.graspnet (GraspNetConfig defaults = the original's sizes:
#   PointNet++ SA(128, 0.02 m, 64) / SA(32, 0.04 m, 128) / group-all, FC 1024-1024, 2-D latent).
# Batch as the original: 1 cloud x 64 of its successful grasps = 64 (cloud, grasp) pairs,
#   Adam 2e-4 without weight decay. The original's learning-rate decay (constant, then linear
#   to 0 over its last epochs) is left out: constant rate.
# val.ode_steps / val.guidance / val.solver do not apply to this model (ignored by its sampler).
name: graspnet_so3
seed: 0
model:
  type: graspnet
  latent_size: 2
  npoint: [128, 32]
  radius: [0.02, 0.04]
  nsample: [64, 128]
  sa_widths: [[64, 64, 128], [128, 128, 256], [256, 256, 512]]
  fc_widths: [1024, 1024]
  kl_weight: 0.01
  confidence_weight: 1.0
  grasps_per_cloud: 64
data:
  source: benchmark
  root: null         # null = src/equigrasp/assets/benchmark_v1
  cloud: full
  augmentation: so3
train:
  steps: 100000
  batch_clouds: 1
  grasps_per_cloud: 64
  lr: 2.0e-4
  weight_decay: 0.0
  precision: bf16   # the backbones in bfloat16 (1.4x faster a step with AMX; without it use full: docs/speed.md)
  checkpoint_every: 500
  log_every: 10
val:
  every: 1000
  objects: 8
  rotations: 1
  grasps: 50
