# AG-Pose, paper preset (CVPR text): one GAFA block with K=${K}, an MLP NOCS head, no Reconstructor,
# rotation augmentation U(0,20) deg, triangular2 cyclic LR 2e-5..5e-4. IAKD and the GAFA block use the
# released code's modules (the text is schematic there). Switch parts with model/rgb_backbone=...,
# model/detector=..., model/gafa=...
defaults:
  - rgb_backbone: resnet
  - detector: iakd
  - gafa: full
  - _self_

_target_: agpose.lit_module.AGPoseModule
_convert_: all
net:
  _target_: agpose.models.AGPose
  point_backbone:
    _target_: agpose.models.pointnet2.PointNet2MSG
  nocs_head:
    _target_: agpose.models.heads.MLPNOCSHead
    dim: ${dim}
    num_categories: ${data.num_categories}
  estimator:
    _target_: agpose.models.heads.PoseSizeEstimator
    dim: ${dim}
  reconstructor: null
  augment: ${augment.points}
  augmentation:
    angle_range_deg: [0.0, 20.0]
  gafa_input: keypoint_features
  num_categories: ${data.num_categories}  # the data config's category count (NOCS 6, HouseCat6D 10)
  # the rotation at test: regressed (the pose estimator's, paper and released code) or keypoint_fit (the fit of
  # the predicted keypoint NOCS onto the keypoints; training is unchanged: sweeps/results/heading_cpu)
  test_rotation: regressed
loss: ${loss}
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 5.0e-4
  fused: true  # one kernel for all parameters (CPU and CUDA): the same update, faster (benchmarks/README.md)
scheduler:
  _target_: torch.optim.lr_scheduler.CyclicLR
  _partial_: true
  base_lr: 2.0e-5
  max_lr: 5.0e-4
  step_size_up: 20000
  mode: triangular2
  cycle_momentum: false
results_dir: ${paths.output_dir}/results
viz_dir: ${paths.output_dir}/viz
num_viz: 4
seed: ${seed}
iou: nocs
category_set: ${data.category_set}  # the evaluation of the data's benchmark (nocs, housecat6d)
on_nonfinite_loss: raise   # raise: stop with the step, frames and loss terms; skip: skip the step and count it
compile: false             # torch.compile the network (in place; checkpoints keep their keys)
compile_backend: inductor
