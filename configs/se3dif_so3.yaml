# PoiNt-SE(3)-DiF baseline (SE(3)-DiffusionFields on point clouds), full point cloud, train
# augmentation "so3". Model: equigrasp.baselines.se3dif.SE3DiFConfig defaults (the original's
# widths: VN encoder k = 20, latent 44 x 3, DeepSDF MLP 8 x 512 with a skip at layer 4, 30
# gripper points, noise scale 0.0032 to 0.74, Langevin 70 noisy + 50 noise-free levels x 2).
# Batch as in the original: 2 clouds x 200 grasps. val.ode_steps / val.guidance / val.solver
# are flow-model options that this model ignores (it samples with its own Langevin settings).
name: se3dif_so3
seed: 0
model:
  type: se3dif
  invariant: false   # the original's MLP inputs (not rotation invariant); true: exactly invariant
data:
  source: benchmark
  root: null         # null = src/equigrasp/assets/benchmark_v1
  cloud: full
  augmentation: so3
train:
  steps: 100000
  batch_clouds: 2
  grasps_per_cloud: 200
  lr: 5.0e-4
  weight_decay: 0.0
  precision: bf16   # the point-feature MLP in bfloat16 (2.0x faster a step with AMX; without it use full: docs/speed.md)
  checkpoint_every: 500
  log_every: 10
val:
  every: 1000
  objects: 8
  rotations: 1
  grasps: 50
  loss_grasps: 200
