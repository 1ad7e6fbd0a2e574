# @package _global_
# Table 6: two-stage GAFA variants (REAL275).
#   python -m agpose.train experiment=ablate_gafa -m data=camera_real   (the paper's table: NOCS data under data/)
#   python -m agpose.train experiment=ablate_gafa -m                    (the same grid on the synthetic data)
#   python -m agpose.train experiment=ablate_gafa -m model/gafa=local    (a subset)
# The data stay what you choose (default: synthetic, generated on first use); add recipe=demo for a
# CPU-sized budget. Tables of synthetic runs are labelled synthetic, never benchmark results.
defaults:
  - override /recipe: paper

task_name: ablate_gafa
experiment_table: table6
tags: [table6]
hydra:
  sweeper:
    params:
      model/gafa: full,none,global,local,vanilla
