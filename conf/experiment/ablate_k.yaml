# @package _global_
# Table 7: GAFA neighbourhood size K (REAL275).
#   python -m agpose.train +experiment=ablate_k -m              (the whole table; needs the NOCS data under data/)
#   python -m agpose.train +experiment=ablate_k -m K=8,16    (a subset)
# On the synthetic data instead: add data=synthetic recipe=demo.
defaults:
  - override /data: camera_real
  - override /recipe: paper

task_name: ablate_k
experiment_table: table7
tags: [table7]
hydra:
  sweeper:
    params:
      K: 8,16,24,32
