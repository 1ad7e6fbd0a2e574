# @package _global_
# Table 5: keypoint loss sets (REAL275).
#   python -m agpose.train experiment=ablate_loss -m data=camera_real   (the paper's table: NOCS data under data/)
#   python -m agpose.train experiment=ablate_loss -m                    (the same grid on the synthetic data)
#   python -m agpose.train experiment=ablate_loss -m loss=div,none    (a subset)
# The data stay what you choose (default: synthetic, generated on first use); add recipe=demo for a
# CPU-sized budget. Tables of synthetic runs are labelled synthetic, never benchmark results.
defaults:
  - override /recipe: paper

task_name: ablate_loss
experiment_table: table5
tags: [table5]
hydra:
  sweeper:
    params:
      loss: div_ocd,div_ucd,div,ocd,none
