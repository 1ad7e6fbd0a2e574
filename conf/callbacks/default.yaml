# epoch_XXX.ckpt at the end of every epoch, last.ckpt every `every_n_train_steps` optimiser steps and at
# the end of every epoch, and the LR per step. Resume with ckpt_path=.../last.ckpt: a run killed mid-epoch
# goes on from its last step with no lost or repeated optimiser step (the loader's place is in the file).
model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: epoch_{epoch:03d}
  auto_insert_metric_name: false
  save_top_k: -1
  every_n_epochs: 1
  save_last: true
  enable_version_counter: false  # both callbacks keep one last.ckpt (each run has its own folder)
last_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  save_top_k: 0
  save_last: true
  every_n_train_steps: 500
  enable_version_counter: false
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: step
