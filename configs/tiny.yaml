# Tiny synthetic run for tests and smoke checks (seconds on one CPU core).
name: tiny
seed: 0
model:
  encoder_widths: [4, 4, 4, 4, 4]
  z_channels: 8
  k: 8
  field_hidden: [16, 16]
data:
  source: synthetic
  cloud: full
  num_points: 128
  augmentation: so3
  synthetic:
    categories: [mug, bowl]
    train_seeds: [0]
    val_seeds: [1]
    test_seeds: [1]
    n_grasps: 64
train:
  steps: 6
  batch_clouds: 2
  grasps_per_cloud: 16
  lr: 1.0e-3
  checkpoint_every: 3
  tensorboard: false
val:
  every: 3
  objects: 2
  rotations: 1
  grasps: 8
  loss_grasps: 16
  ode_steps: 4
