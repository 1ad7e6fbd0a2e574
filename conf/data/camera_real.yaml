# CAMERA + REAL mixed in every batch (3:1, as the official code), tested on REAL275.
defaults:
  - base
  - _self_

dataset: camera_real
benchmark: REAL275
sources: [camera, real]
test_split: REAL275
prepare_items: [camera_train_list, camera_frames, camera_composed, camera_models, real_train_list, real_frames, real_models,
  real275_results]
