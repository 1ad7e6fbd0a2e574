# @package _global_
# Table 5: keypoint loss sets (REAL275).
#   python -m agpose.train +experiment=ablate_loss -m              (the whole table; needs the NOCS data under data/)
#   python -m agpose.train +experiment=ablate_loss -m loss=div,none    (a subset)
# On the synthetic data instead: add data=synthetic recipe=demo.
defaults:
  - override /data: camera_real
  - override /recipe: paper

task_name: ablate_loss
experiment_table: table5
tags: [table5]
hydra:
  sweeper:
    params:
      loss: div_ocd,div_ucd,div,ocd,none
