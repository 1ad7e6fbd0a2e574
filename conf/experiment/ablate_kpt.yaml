# @package _global_
# Table 4: number of keypoints N_kpt (REAL275).
#   python -m agpose.train +experiment=ablate_kpt -m              (the whole table; needs the NOCS data under data/)
#   python -m agpose.train +experiment=ablate_kpt -m kpt=16,32    (a subset)
# On the synthetic data instead: add data=synthetic recipe=demo.
defaults:
  - override /data: camera_real
  - override /recipe: paper

task_name: ablate_kpt
experiment_table: table4
tags: [table4]
hydra:
  sweeper:
    params:
      kpt: 16,32,64,96,128
