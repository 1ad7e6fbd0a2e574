# @package _global_
# CPU-sized training budget for the synthetic main job (measured: sweeps/results/main_job_cpu):
# the paper network at a 32x32 crop (paper 192) on 512 points (paper 1024), batches of 8, 7 epochs
# of 50 batches (350 steps), one triangular LR cycle 2e-5..5e-4..2e-5, without the online point
# augmentation (at this budget it costs rotation accuracy: sweeps/results/rotation_cpu_budget).
# At test it reads the rotation off the keypoint NOCS (model.net.test_rotation=keypoint_fit), not the pose
# regressor, which lags at this budget (sweeps/results/heading_cpu); training is unchanged, and
# `python -m agpose.eval ckpt_path=... test_rotation=regressed` scores the same weights the paper's way.
# This is a budget, not a different network: the same modules and widths as the paper preset.
data:
  image_size: 32
  num_points: 512
  batch_size: 8
  num_mini_batch_per_epoch: 50
  val_max_frames: 12
trainer:
  max_epochs: 7
augment:
  points: false
pretrained_if_missing: random  # the ImageNet ResNet when its file is cached, else random weights (logged)
model:
  net:
    test_rotation: keypoint_fit
  scheduler:
    step_size_up: 175
callbacks:
  last_checkpoint:
    every_n_train_steps: 50  # a resumable point every 50 steps
