# AG-Pose, the released code's extended version (ResNet backbone): two GAFA blocks K=[16,32], the binned
# NOCS head with self-attention, the Reconstructor, rotation augmentation U(-20,20) deg, torch CyclicLR
# "triangular" with a 20k-iteration half cycle (recipe=official). Pair it with loss=official and recipe=official, or use
# experiment=official_resnet / official_dino. Checkpoints of the official code load with agpose.models.load_official.
defaults:
  - agpose
  - /preset/agpose_official  # K: [16, 32] at the top level, where ${K} is read
  - _self_

net:
  nocs_head:
    _target_: agpose.models.heads.BinnedNOCSHead  # dim and num_categories from agpose.yaml
    bins: 64
  reconstructor:
    _target_: agpose.models.heads.Reconstructor
    dim: ${dim}
    points_per_keypoint: 10
  augmentation:
    angle_range_deg: [-20.0, 20.0]
