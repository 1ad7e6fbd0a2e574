# The released code's loss: chamfer to all points 2, diversity 10, NOCS 2, pose 0.3, reconstruction 15
# (masked), offsets 1. Needs the Reconstructor: model=agpose_official (or +experiment=official_resnet / official_dino).
defaults:
  - base
  - _self_

chamfer: ucd
w_cd: 2.0
w_nocs: 2.0
w_recon: 15.0
w_delta: 1.0
