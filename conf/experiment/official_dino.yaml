# @package _global_
# The released code's default configuration (config/REAL/camera_real.yaml, rgb_backbone: dino): the extended
# network with the frozen DINOv2 ViT-S/14 image backbone, the official loss and recipe, on REAL275.
#   python -m agpose.train experiment=official_dino       (needs the NOCS data under data/ and the DINOv2 file)
defaults:
  - override /data: camera_real
  - override /model: agpose_official
  - override /model/rgb_backbone: dino
  - override /loss: official
  - override /recipe: official
task_name: official_dino
tags: [official, dino]
matmul_precision: highest  # float32 matmuls, as the released code trains (TF32 off)
