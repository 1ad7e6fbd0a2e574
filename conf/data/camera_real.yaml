# CAMERA + REAL mixed in every batch (3:1, as the official code), tested on REAL275.
defaults:
  - base
  - _self_

dataset: camera_real
mix_ratio: [3, 1]
