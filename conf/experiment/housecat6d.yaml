# @package _global_
# HouseCat6D as the released code trains it: the extended network with the frozen DINOv2 backbone (its config's
# rgb_backbone: dino), the official loss, the HouseCat6D recipe; ten categories (data.num_categories: 10).
#   python -m agpose.train experiment=housecat6d data.root=/path/to/housecat6d
defaults:
  - override /data: housecat6d
  - override /model: agpose_official
  - override /model/rgb_backbone: dino
  - override /loss: official
  - override /recipe: housecat6d
task_name: housecat6d
tags: [housecat6d, dino]
experiment_table: housecat6d
matmul_precision: highest  # float32 matmuls, as the released code trains (TF32 off)
