# The synthetic NOCS-layout dataset (agpose.data.synthetic), generated under data/synthetic on first use.
# Trains on its CAMERA-like + REAL-like frames (3:1 per batch) and tests on REAL-like held-out instances; validates
# on its CAMERA25-like split (frames and instances of their own: none of the test's), which selects best.ckpt.
defaults:
  - base
  - _self_

dataset: synthetic
benchmark: synthetic
sources: [camera, real]
test_split: REAL275
prepare_items: [camera_train_list, camera_frames, camera_composed, camera_models, real_train_list, real_frames, real_models,
  camera25_results, real275_results]
root: ${paths.data_dir}/synthetic
num_mini_batch_per_epoch: null
val_split: CAMERA25
val_max_frames: null
num_workers: 2
pin_memory: false
synthetic:
  n_train: 150
  n_test: 50
  seed: 0
