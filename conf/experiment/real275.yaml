# @package _global_
# Table 1: AG-Pose on REAL275, paper preset and recipe, trained on CAMERA + REAL (3:1 per batch).
#   python -m agpose.train experiment=real275          (needs the NOCS data under data/)
defaults:
  - override /data: camera_real
  - override /recipe: paper
task_name: real275
experiment_table: table1
tags: [table1]
