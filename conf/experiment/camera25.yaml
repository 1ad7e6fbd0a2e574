# @package _global_
# Table 2: AG-Pose on CAMERA25, paper preset and recipe, trained on CAMERA only.
#   python -m agpose.train experiment=camera25         (needs the NOCS data under data/)
defaults:
  - override /data: camera25
  - override /recipe: paper
task_name: camera25
experiment_table: table2
tags: [table2]
