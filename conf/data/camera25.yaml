# CAMERA25: train on CAMERA train (composed depths), test on CAMERA25 (segmentation_results/CAMERA25).
defaults:
  - base
  - _self_

dataset: camera25
