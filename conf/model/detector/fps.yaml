# @package model.net.detector
# Table 3 baseline: farthest-point keypoints, features from F_obj, extra MLPs matching IAKD's parameters.
_target_: agpose.models.detectors.FPSDetector
kpt: ${kpt}
dim: ${dim}
num_blocks: 4
matches:  # the detector whose parameter count the MLPs match: the IAKD of iakd.yaml, which FPS replaces
  _target_: agpose.models.detectors.IAKD
  _partial_: true
  num_blocks: 4
  heads: 4
  ffn_dim: 256
  temperature: 0.1
  norm_first: true
  self_attention: true
  ffn: true
