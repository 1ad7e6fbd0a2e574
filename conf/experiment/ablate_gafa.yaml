# @package _global_
# Table 6: two-stage GAFA variants (REAL275).
#   python -m agpose.train +experiment=ablate_gafa -m              (the whole table; needs the NOCS data under data/)
#   python -m agpose.train +experiment=ablate_gafa -m model/gafa=local    (a subset)
# On the synthetic data instead: add data=synthetic recipe=demo.
defaults:
  - override /data: camera_real
  - override /recipe: paper

task_name: ablate_gafa
experiment_table: table6
tags: [table6]
hydra:
  sweeper:
    params:
      model/gafa: full,none,global,local,vanilla
