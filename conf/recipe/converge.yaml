# @package _global_
# Convergence budget for a CPU (measured: sweeps/results/converge_cpu): the paper network on the synthetic data at a 32x32
# crop (paper 192), batches of 8, 11 epochs of 150 batches (1,650 steps), one triangular LR cycle
# 2e-5..5e-4..2e-5, the held-out validation (25 frames) after every epoch for the learning curve, without the
# online point augmentation (at this budget it costs rotation accuracy: sweeps/results/rotation_cpu_budget).
# At test it reads the rotation off the keypoint NOCS (model.net.test_rotation=keypoint_fit), not the pose
# regressor, which lags at this budget (sweeps/results/heading_cpu); training is unchanged, and
# `python -m agpose.eval ckpt_path=... test_rotation=regressed` scores the same weights the paper's way.
# This is a budget, not a different network: the same modules and widths as the paper preset.
data:
  image_size: 32
  batch_size: 8
  num_mini_batch_per_epoch: 150
  val_max_frames: 25
trainer:
  max_epochs: 11
augment:
  points: false
pretrained_if_missing: random  # the ImageNet ResNet when its file is cached, else random weights (logged)
model:
  net:
    test_rotation: keypoint_fit
  scheduler:
    step_size_up: 825
callbacks:
  last_checkpoint:
    every_n_train_steps: 50
