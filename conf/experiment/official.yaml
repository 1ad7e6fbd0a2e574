# @package _global_
# The released code's extended AG-Pose on REAL275: official network, loss and recipe.
#   python -m agpose.train +experiment=official
defaults:
  - override /data: camera_real
  - override /model: agpose_official
  - override /loss: official
  - override /recipe: official
task_name: official
tags: [official]
matmul_precision: highest  # float32 matmuls, as the released code trains (TF32 off)
