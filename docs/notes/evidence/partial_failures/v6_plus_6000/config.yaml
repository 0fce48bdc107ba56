name: partial_none_moments
seed: 0
model:
  moment_channels: true
data:
  source: benchmark
  root: v6
  categories: null
  cloud: partial
  num_points: null
  augmentation: none
  acronym:
    grasps_dir: null
    mesh_root: null
    split_file: null
    min_success: 100
  synthetic:
    categories:
    - laptop
    - mug
    - bowl
    - pencil
    train_seeds:
    - 0
    - 1
    - 2
    - 3
    val_seeds:
    - 4
    test_seeds:
    - 5
    n_grasps: 200
train:
  steps: 6000
  batch_clouds: 4
  grasps_per_cloud: 1000
  lr: 0.0005
  weight_decay: 1.0e-05
  grad_clip: null
  lr_schedule: cosine
  warmup_steps: 50
  lr_min: 2.0e-05
  log_every: 10
  checkpoint_every: 100
  device: auto
  dtype: float32
  precision: fast32
  compile: true
  tensorboard: true
  threads: 2
  init_from: src/equigrasp/assets/models/partial
val:
  every: 1000
  objects: 8
  rotations: 1
  grasps: 50
  loss_grasps: 200
  ode_steps: 20
  guidance: 2.0
  solver: rkmk4
