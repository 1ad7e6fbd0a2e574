# @package _global_
# The released code's extended AG-Pose on REAL275 with the ResNet-18 image backbone (rgb_backbone: resnet in the
# released config/REAL/camera_real.yaml): official network, loss and recipe. The released default backbone is
# DINOv2: experiment=official_dino.
#   python -m agpose.train experiment=official_resnet
defaults:
  - override /data: camera_real
  - override /model: agpose_official
  - override /loss: official
  - override /recipe: official
task_name: official_resnet
tags: [official, resnet]
matmul_precision: highest  # float32 matmuls, as the released code trains (TF32 off)
