# What every dataset of conf/data/ shares: the NOCS reader's settings at the paper's values (recipes change
# the budget: crop, points, batch, batches per epoch). The other files of conf/data/ are deltas on this one.
# This file is the one definition of every data setting: the data module takes no key it does not list, and a
# Python caller's defaults are read from here (agpose.data.datasets.data_config).
_target_: agpose.data.datamodule.NOCSDataModule
dataset: ???               # its name (metrics.json, agpose.tables): each file of conf/data/ sets it
# What a dataset is, here and nowhere else (agpose.data.datasets reads it from these files): its on-disk layout
# (the readers: a name of agpose.data.layout.LAYOUTS, nocs (docs/nocs-data-format.md) or housecat6d, or the import
# path of a Layout class of your own, e.g. my_readers.MyLayout; docs/extending.md), the benchmark its test split is reported as (agpose.tables),
# its training sources (NOCS: camera, real, mixed by mix_ratio), and the items `python -m agpose.data.prepare
# --dataset NAME` checks. A new dataset of a known layout is one file of conf/data/ (docs/extending.md).
layout: nocs
benchmark: ???
sources: []
prepare_items: []
num_categories: 6         # the dataset's categories (NOCS 6, HouseCat6D 10); the network reads it (conf/model/)
category_set: nocs        # its category set (agpose.geometry.CATEGORY_SETS): nocs or housecat6d
root: ${paths.data_dir}
test_split: null           # NOCS: the test split, CAMERA25 or REAL275 (each NOCS file sets its own; override to test another)
image_size: 192
num_points: 1024
batch_size: 24
mix_ratio: [3, 1]          # CAMERA : REAL samples per batch when a dataset trains on both sources (official 3:1)
test_batch_size: 1         # frames per test / val batch
num_mini_batch_per_epoch: 4000
# the frames that validate: test (the test split's own frames: monitoring only, so no best.ckpt, and the log says
# so), or a split disjoint from the test: CAMERA25 / REAL275 (the one the run does not test on, e.g.
# data.val_split=CAMERA25 for a REAL275 run: needs camera_val25K.zip and its segmentation results), HouseCat6D val
val_split: test
val_max_frames: 500        # validate on the first frames of the validation split only (null: all)
num_workers: 8
pin_memory: true
persistent_workers: true   # keep the loader workers between epochs (only with num_workers > 0)
seed: ${seed}
on_bad_frame: skip         # a bad training frame: another draw, counted (train/bad_frames) and logged once
on_bad_test_frame: raise   # a bad test frame stops the run (skip: its objects count as misses)
max_bad_fraction: 0.01     # stop when more than 1% of an epoch's training draws are bad frames
max_skips: 100             # a training item gives up (raises) after this many bad frames in a row
train_categories: null     # NOCS data: train on these categories alone, e.g. [camera,laptop,mug] (null: all six)
object_aware: true         # pc_mask from the instance's model points (the NOCS readers; released HouseCat6D: false)
outlier_threshold: 0.1     # pc_mask distance threshold in NOCS units (official 0.1)
fill_holes: true           # IP-Basic hole filling of the depth inside each crop (released: on)
min_pixels: 16             # a test detection is kept with more valid pixels than this (official 16)
point_noise: ${augment.point_noise}
color_jitter: ${augment.color_jitter}
image_noise: ${augment.image_noise}
layout_options: {}         # the settings of the dataset's layout alone (e.g. the BOP layout's split folders)
synthetic: null            # the synthetic datasets: agpose.data.synthetic.generate's n_train, n_test, seed
