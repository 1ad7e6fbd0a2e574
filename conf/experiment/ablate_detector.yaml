# @package _global_
# Table 3: IAKD vs FPS keypoints (REAL275).
#   python -m agpose.train +experiment=ablate_detector -m              (the whole table; needs the NOCS data under data/)
#   python -m agpose.train +experiment=ablate_detector -m model/detector=fps    (a subset)
# On the synthetic data instead: add data=synthetic recipe=demo.
defaults:
  - override /data: camera_real
  - override /recipe: paper

task_name: ablate_detector
experiment_table: table3
tags: [table3]
hydra:
  sweeper:
    params:
      model/detector: iakd,fps
