task_name: converge
tags:
- dev
kpt: 96
K: 16
seed: 1
ckpt_path: null
train: true
test: true
experiment_table: null
data:
  _target_: agpose.data.datamodule.NOCSDataModule
  dataset: synthetic
  root: ${paths.data_dir}/synthetic
  image_size: 32
  num_points: 1024
  batch_size: 8
  mix_ratio:
  - 3
  - 1
  num_mini_batch_per_epoch: 150
  val_max_frames: 25
  num_workers: 2
  pin_memory: false
  seed: ${seed}
  on_bad_frame: raise
  synthetic:
    n_train: 150
    n_test: 50
    seed: 0
model:
  net:
    detector:
      _target_: agpose.models.detectors.IAKD
      kpt: ${kpt}
      dim: 256
      num_blocks: 4
      heads: 4
      ffn_dim: 256
      temperature: 0.1
      norm_first: true
      self_attention: true
      ffn: true
    gafa:
      _target_: agpose.models.gafa.GAFA
      variant: full
      dim: 256
      K: ${K}
    _target_: agpose.models.AGPose
    rgb_backbone:
      _target_: agpose.models.psp_resnet.PSPResNet18
      out_dim: 128
      pretrained_path: null
    point_backbone:
      _target_: agpose.models.pointnet2.PointNet2MSG
    nocs_head:
      _target_: agpose.models.heads.MLPNOCSHead
      dim: 256
      num_categories: 6
    estimator:
      _target_: agpose.models.heads.PoseSizeEstimator
      dim: 256
    reconstructor: null
    augment: false
    augmentation:
      angle_range_deg:
      - 0.0
      - 20.0
    gafa_input: keypoint_features
    num_categories: 6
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
    max_lr: 0.0005
    step_size_up: 825
    mode: triangular2
    cycle_momentum: false
  results_dir: ${paths.output_dir}/results
  viz_dir: ${paths.output_dir}/viz
  num_viz: 4
  seed: ${seed}
  iou: nocs
  on_nonfinite_loss: raise
  compile: false
  compile_backend: inductor
loss:
  _target_: agpose.losses.LossSet.preset
  name: div_ocd
trainer:
  _target_: lightning.pytorch.Trainer
  default_root_dir: ${paths.output_dir}
  accelerator: auto
  devices: 1
  max_epochs: 11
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
logger:
  csv:
    _target_: lightning.pytorch.loggers.CSVLogger
    save_dir: ${paths.output_dir}
    name: csv
callbacks:
  model_checkpoint:
    _target_: lightning.pytorch.callbacks.ModelCheckpoint
    dirpath: ${paths.output_dir}/checkpoints
    filename: epoch_{epoch:03d}
    auto_insert_metric_name: false
    save_top_k: -1
    every_n_epochs: 1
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
