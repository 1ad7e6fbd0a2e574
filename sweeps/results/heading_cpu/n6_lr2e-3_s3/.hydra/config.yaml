task_name: n6_lr2e-3_s3
tags:
- dev
kpt: 96
K: 16
augment:
  points: false
  point_noise: true
  color_jitter: true
  image_noise: true
pretrained_if_missing: random
dim: 256
seed: 3
matmul_precision: high
ckpt_path: null
train: true
test: true
experiment_table: null
data:
  _target_: agpose.data.datamodule.NOCSDataModule
  dataset: synthetic
  num_categories: 6
  category_set: nocs
  root: ${paths.data_dir}/synthetic
  image_size: 32
  num_points: 512
  batch_size: 8
  num_mini_batch_per_epoch: 50
  val_max_frames: 12
  num_workers: 2
  pin_memory: false
  seed: ${seed}
  on_bad_frame: skip
  on_bad_test_frame: raise
  max_bad_fraction: 0.01
  train_categories: null
  point_noise: ${augment.point_noise}
  color_jitter: ${augment.color_jitter}
  image_noise: ${augment.image_noise}
  mix_ratio:
  - 3
  - 1
  synthetic:
    n_train: 150
    n_test: 50
    seed: 0
model:
  net:
    rgb_backbone:
      _target_: agpose.models.psp_resnet.PSPResNet18
      out_dim: 128
      pretrained: imagenet
      if_missing: ${pretrained_if_missing}
    detector:
      _target_: agpose.models.detectors.IAKD
      kpt: ${kpt}
      dim: ${dim}
      num_blocks: 4
      heads: 4
      ffn_dim: 256
      temperature: 0.1
      norm_first: true
      self_attention: true
      ffn: true
    gafa:
      _target_: agpose.models.gafa.GAFA
      block:
        _target_: agpose.models.gafa.FullBlock
        _partial_: true
      dim: ${dim}
      K: ${K}
    _target_: agpose.models.AGPose
    point_backbone:
      _target_: agpose.models.pointnet2.PointNet2MSG
    nocs_head:
      _target_: agpose.models.heads.MLPNOCSHead
      dim: ${dim}
      num_categories: ${data.num_categories}
    estimator:
      _target_: agpose.models.heads.PoseSizeEstimator
      dim: ${dim}
    reconstructor: null
    augment: ${augment.points}
    augmentation:
      angle_range_deg:
      - 0.0
      - 20.0
    gafa_input: keypoint_features
    num_categories: ${data.num_categories}
    test_rotation: keypoint_fit
  _target_: agpose.lit_module.AGPoseModule
  _convert_: all
  loss: ${loss}
  optimizer:
    _target_: torch.optim.Adam
    _partial_: true
    lr: 0.0005
    fused: true
  scheduler:
    _target_: torch.optim.lr_scheduler.CyclicLR
    _partial_: true
    base_lr: 2.0e-05
    max_lr: 0.002
    step_size_up: 175
    mode: triangular2
    cycle_momentum: false
  results_dir: ${paths.output_dir}/results
  viz_dir: ${paths.output_dir}/viz
  num_viz: 4
  seed: ${seed}
  iou: nocs
  category_set: ${data.category_set}
  on_nonfinite_loss: raise
  compile: false
  compile_backend: inductor
loss:
  _target_: agpose.losses.LossSet
  _recursive_: false
  terms:
    cd:
      _target_: agpose.losses.KeypointChamfer
      weight: 1.0
      masked: true
      th2: 0.1
    div:
      _target_: agpose.losses.KeypointDiversity
      weight: 10.0
      th: 0.01
      form: official
    nocs:
      _target_: agpose.losses.KeypointNOCS
      weight: 1.0
      beta: 0.1
    pose:
      _target_: agpose.losses.PoseSize
      weight: 0.3
    recon:
      _target_: agpose.losses.Reconstruction
      weight: 0.0
      masked: true
      th2: 0.1
    delta:
      _target_: agpose.losses.ReconstructionOffsets
      weight: 0.0
  domain_weights: null
trainer:
  _target_: lightning.pytorch.Trainer
  default_root_dir: ${paths.output_dir}
  accelerator: auto
  devices: 1
  max_epochs: 7
  check_val_every_n_epoch: 1
  log_every_n_steps: 10
  num_sanity_val_steps: 0
  deterministic: false
  use_distributed_sampler: false
  max_steps: -1
  precision: 32-true
  fast_dev_run: false
  limit_train_batches: null
  limit_val_batches: null
  limit_test_batches: null
  gradient_clip_val: null
  accumulate_grad_batches: 1
logger:
  csv:
    _target_: lightning.pytorch.loggers.CSVLogger
    save_dir: ${paths.output_dir}
    name: csv
callbacks:
  best_checkpoint:
    _target_: lightning.pytorch.callbacks.ModelCheckpoint
    dirpath: ${paths.output_dir}/checkpoints
    filename: best
    monitor: val/mean/5deg2cm
    mode: max
    save_top_k: 1
    save_weights_only: true
    auto_insert_metric_name: false
    enable_version_counter: false
  model_checkpoint:
    _target_: lightning.pytorch.callbacks.ModelCheckpoint
    dirpath: ${paths.output_dir}/checkpoints
    filename: epoch_{epoch:03d}
    auto_insert_metric_name: false
    save_top_k: -1
    every_n_epochs: 0
    save_weights_only: true
    save_last: false
    enable_version_counter: false
  last_checkpoint:
    _target_: lightning.pytorch.callbacks.ModelCheckpoint
    dirpath: ${paths.output_dir}/checkpoints
    save_top_k: 0
    save_last: true
    every_n_train_steps: 50
    enable_version_counter: false
  epoch_end_checkpoint:
    _target_: lightning.pytorch.callbacks.ModelCheckpoint
    dirpath: ${paths.output_dir}/checkpoints
    filename: last
    monitor: step
    mode: max
    save_top_k: 1
    every_n_epochs: 1
    enable_version_counter: false
  lr_monitor:
    _target_: lightning.pytorch.callbacks.LearningRateMonitor
    logging_interval: step
paths:
  root_dir: ${agpose.cwd:}
  data_dir: ${paths.root_dir}/data
  log_dir: ${paths.root_dir}/logs
  output_dir: ${hydra:runtime.output_dir}
