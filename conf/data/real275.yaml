# REAL275 with REAL-train only: train on real/train, test on REAL275 (segmentation_results/REAL275).
# The paper's REAL275 numbers train on CAMERA + REAL: use data=camera_real (experiment=real275 does).
defaults:
  - base
  - _self_

dataset: real275
benchmark: REAL275
sources: [real]
test_split: REAL275
prepare_items: [real_train_list, real_frames, real_models, real275_results]
