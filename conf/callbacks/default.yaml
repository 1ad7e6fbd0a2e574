# A checkpoint every epoch plus last.ckpt (resume with ckpt_path=.../last.ckpt), and the LR per step.
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: epoch_{epoch:03d}
  auto_insert_metric_name: false
  save_top_k: -1
  every_n_epochs: 1
  save_last: true
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
