# @package model.net.detector
# Table 3 baseline: farthest-point keypoints, features from F_obj, extra MLPs matching IAKD's parameters.
_target_: agpose.models.detectors.FPSDetector
kpt: ${kpt}
dim: ${dim}
num_blocks: 4
heads: 4
ffn_dim: 256
