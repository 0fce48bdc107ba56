name: graspnet_none
seed: 0
model:
  type: graspnet
  latent_size: 2
  npoint:
  - 128
  - 32
  radius:
  - 0.02
  - 0.04
  nsample:
  - 64
  - 128
  sa_widths:
  - - 64
    - 64
    - 128
  - - 128
    - 128
    - 256
  - - 256
    - 256
    - 512
  fc_widths:
  - 1024
  - 1024
  kl_weight: 0.01
  confidence_weight: 1.0
  grasps_per_cloud: 64
data:
  source: benchmark
  root: null
  categories: null
  cloud: full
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
  steps: 700
  batch_clouds: 1
  grasps_per_cloud: 64
  lr: 0.0002
  weight_decay: 0.0
  grad_clip: null
  lr_schedule: constant
  warmup_steps: 0
  lr_min: 0.0
  log_every: 10
  checkpoint_every: 50
  device: auto
  dtype: float32
  precision: bf16
  compile: false
  tensorboard: false
  threads: 2
  init_from: null
val:
  every: 350
  objects: 8
  rotations: 1
  grasps: 50
  loss_grasps: 200
  ode_steps: 20
  guidance: 2.0
  solver: rkmk4
