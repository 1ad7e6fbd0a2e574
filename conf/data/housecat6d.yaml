# HouseCat6D (agpose.data.housecat6d), as the released code reads it (provider/housecat6d_dataset.py): train on
# every scene*/ frame, one random instance each, one pass over the frames per epoch (batches of 36, drop last);
# test on test_scene*/ with the labels as detections. 224x224 crops, 1024 points (config/HouseCat6D/housecat6d.yaml).
# Ten categories (box ... tube): the network's category count follows (conf/model/ reads data.num_categories).
defaults:
  - base
  - _self_

dataset: housecat6d
layout: housecat6d
benchmark: HouseCat6D
root: ${paths.data_dir}/housecat6d
num_categories: 10
category_set: housecat6d
image_size: 224
num_points: 1024
batch_size: 36
num_mini_batch_per_epoch: null   # one pass over the training frames per epoch
object_aware: false              # the released HouseCat6D training has no object-aware mask (obj_aware: False)
