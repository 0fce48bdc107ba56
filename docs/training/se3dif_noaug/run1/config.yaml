name: se3dif_none
seed: 0
model:
  type: se3dif
  invariant: false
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
  steps: 3000
  batch_clouds: 2
  grasps_per_cloud: 200
  lr: 0.0005
  weight_decay: 0.0
  grad_clip: null
  lr_schedule: constant
  warmup_steps: 0
  lr_min: 0.0
  log_every: 10
  checkpoint_every: 200
  device: auto
  dtype: float32
  precision: bf16
  compile: false
  tensorboard: false
  threads: 2
  init_from: null
val:
  every: 1500
  objects: 8
  rotations: 1
  grasps: 50
  loss_grasps: 200
  ode_steps: 20
  guidance: 2.0
  solver: rkmk4
