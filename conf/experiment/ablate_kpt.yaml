# @package _global_
# Table 4: number of keypoints N_kpt (REAL275).
#   python -m agpose.train experiment=ablate_kpt -m data=camera_real   (the paper's table: NOCS data under data/)
#   python -m agpose.train experiment=ablate_kpt -m                    (the same grid on the synthetic data)
#   python -m agpose.train experiment=ablate_kpt -m kpt=16,32    (a subset)
# The data stay what you choose (default: synthetic, generated on first use); add recipe=demo for a
# CPU-sized budget. Tables of synthetic runs are labelled synthetic, never benchmark results.
defaults:
  - override /recipe: paper

task_name: ablate_kpt
experiment_table: table4
tags: [table4]
hydra:
  sweeper:
    params:
      kpt: 16,32,64,96,128
