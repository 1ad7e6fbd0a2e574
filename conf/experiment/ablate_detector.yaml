# @package _global_
# Table 3: IAKD vs FPS keypoints (REAL275).
#   python -m agpose.train experiment=ablate_detector -m data=camera_real   (the paper's table: NOCS data under data/)
#   python -m agpose.train experiment=ablate_detector -m                    (the same grid on the synthetic data)
#   python -m agpose.train experiment=ablate_detector -m model/detector=fps    (a subset)
# The data stay what you choose (default: synthetic, generated on first use); add recipe=demo for a
# CPU-sized budget. Tables of synthetic runs are labelled synthetic, never benchmark results.
defaults:
  - override /recipe: paper

task_name: ablate_detector
experiment_table: table3
tags: [table3]
hydra:
  sweeper:
    params:
      model/detector: iakd,fps
