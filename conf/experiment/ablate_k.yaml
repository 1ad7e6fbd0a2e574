# @package _global_
# Table 7: GAFA neighbourhood size K (REAL275).
#   python -m agpose.train experiment=ablate_k -m data=camera_real   (the paper's table: NOCS data under data/)
#   python -m agpose.train experiment=ablate_k -m                    (the same grid on the synthetic data)
#   python -m agpose.train experiment=ablate_k -m K=8,16    (a subset)
# The data stay what you choose (default: synthetic, generated on first use); add recipe=demo for a
# CPU-sized budget. Tables of synthetic runs are labelled synthetic, never benchmark results.
defaults:
  - override /recipe: paper

task_name: ablate_k
experiment_table: table7
tags: [table7]
hydra:
  sweeper:
    params:
      K: 8,16,24,32
