# @package _global_
# CPU-sized training budget for the synthetic main job (about 10 minutes on 2 cores): the paper network
# at a 64x64 crop (paper 192), batches of 8, 6 epochs of 25 batches, one triangular LR cycle.
# This is a budget, not a different network: the same modules and widths as the paper preset.
data:
  image_size: 64
  batch_size: 8
  num_mini_batch_per_epoch: 25
  val_max_frames: 12
  synthetic:
    n_train: 150
    n_test: 50
trainer:
  max_epochs: 6
model:
  scheduler:
    step_size_up: 75
callbacks:
  last_checkpoint:
    every_n_train_steps: 10  # about 30 s of CPU training
