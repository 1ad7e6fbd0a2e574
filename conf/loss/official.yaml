# The released code's loss: chamfer to all points 2, diversity 10, NOCS 2, pose 0.3, reconstruction 15
# (masked), offsets 1. Needs the Reconstructor: model=agpose_official (or experiment=official_resnet / official_dino).
defaults:
  - base
  - _self_

terms:
  cd:
    weight: 2.0
    masked: false
  nocs:
    weight: 2.0
  recon:
    weight: 15.0
  delta:
    weight: 1.0
