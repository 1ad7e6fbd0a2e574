# CAMERA + REAL mixed in every batch (3:1, as the official code), tested on REAL275.
_target_: agpose.data.datamodule.NOCSDataModule
dataset: camera_real
root: ${paths.data_dir}
image_size: 192
num_points: 1024
batch_size: 24
mix_ratio: [3, 1]
num_mini_batch_per_epoch: 4000
val_max_frames: 500
num_workers: 8
pin_memory: true
seed: ${seed}
on_bad_frame: raise
