# REAL275 with REAL-train only: train on real/train, test on REAL275 (segmentation_results/REAL275).
# The paper's REAL275 numbers train on CAMERA + REAL: use data=camera_real (experiment=real275 does).
_target_: agpose.data.datamodule.NOCSDataModule
dataset: real275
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
