# The synthetic NOCS-layout dataset (agpose.data.synthetic), generated under data/synthetic on first use.
# Trains on its CAMERA-like + REAL-like frames (3:1 per batch) and tests on REAL-like held-out instances.
_target_: agpose.data.datamodule.NOCSDataModule
dataset: synthetic
root: ${paths.data_dir}/synthetic
image_size: 192
num_points: 1024
batch_size: 24
mix_ratio: [3, 1]
num_mini_batch_per_epoch: null
val_max_frames: null
num_workers: 2
pin_memory: false
seed: ${seed}
on_bad_frame: raise
synthetic:
  n_train: 150
  n_test: 50
  seed: 0
