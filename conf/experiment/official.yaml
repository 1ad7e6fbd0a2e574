# @package _global_
# The earlier name of experiment=official_resnet (the released network with the ResNet-18 image backbone), kept
# so that earlier commands and run folders (resume=) still work; new commands should name the backbone:
# official_resnet or official_dino (the released default).
defaults:
  - official_resnet
