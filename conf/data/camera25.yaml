# CAMERA25: train on CAMERA train (composed depths), test on CAMERA25 (segmentation_results/CAMERA25).
_target_: agpose.data.datamodule.NOCSDataModule
dataset: camera25
root: ${paths.data_dir}
image_size: 192
num_points: 1024
batch_size: 24
num_mini_batch_per_epoch: 4000
val_max_frames: 500
num_workers: 8
pin_memory: true
seed: ${seed}
on_bad_frame: raise
