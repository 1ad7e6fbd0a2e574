# CAMERA25: train on CAMERA train (composed depths), test on CAMERA25 (segmentation_results/CAMERA25).
defaults:
  - base
  - _self_

dataset: camera25
benchmark: CAMERA25
sources: [camera]
test_split: CAMERA25
prepare_items: [camera_train_list, camera_frames, camera_composed, camera_models, camera25_results]
