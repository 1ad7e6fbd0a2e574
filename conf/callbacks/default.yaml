# What a run keeps in <run dir>/checkpoints (sizes for the paper network), whatever its number of epochs:
#   last.ckpt       the whole training state: weights, Adam moments, LR schedule and the loader's place in
#                   the epoch (about 290 MB), every `last_checkpoint.every_n_train_steps` optimiser steps and
#                   at the end of every epoch;
#   best.ckpt       the weights of the epoch with the best validation mean 5°2cm, only when the validation
#                   frames are not the test split's (data.val_split): a checkpoint is never chosen on the frames
#                   it is scored on; with the network config and crop size (about 100 MB);
#   epoch_XXX.ckpt  the weights every `model_checkpoint.every_n_epochs` epochs (100 MB each): 0, the default,
#                   writes none; callbacks.model_checkpoint.every_n_epochs=10 keeps every tenth.
# Every file records how its weights were chosen (agpose_weights: selection last / best / epoch, step, epoch,
# and for best the metric, score and validation split): agpose.eval prints it and metrics.json keeps it.
# A 30-epoch paper run keeps about 390 MB (every epoch's file would be 3 GB). Resume with
# ckpt_path=.../last.ckpt: a run killed mid-epoch goes on from its last step with no lost or repeated step.
best_checkpoint:
  _target_: agpose.checkpoint.WeightsCheckpoint
  selection: best
  dirpath: ${paths.output_dir}/checkpoints
  filename: best
  monitor: val/mean/5deg2cm
  mode: max
  save_top_k: 1
  save_weights_only: true
  auto_insert_metric_name: false
  enable_version_counter: false
model_checkpoint:
  _target_: agpose.checkpoint.WeightsCheckpoint
  selection: epoch
  dirpath: ${paths.output_dir}/checkpoints
  filename: epoch_{epoch:03d}
  auto_insert_metric_name: false
  save_top_k: -1
  every_n_epochs: 0
  save_weights_only: true
  save_last: false
  enable_version_counter: false  # each run has its own folder: one file per name, never name-v1.ckpt
last_checkpoint:
  _target_: agpose.checkpoint.WeightsCheckpoint
  selection: last
  dirpath: ${paths.output_dir}/checkpoints
  save_top_k: 0
  save_last: true  # also at the end of training, when no step checkpoint was written
  every_n_train_steps: 500
  enable_version_counter: false
epoch_end_checkpoint:
  # last.ckpt at the end of every epoch: keep the one file with the highest step
  _target_: agpose.checkpoint.WeightsCheckpoint
  selection: last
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
