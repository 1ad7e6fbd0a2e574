# Evaluate a checkpoint: `python -m agpose.eval ckpt_path=PATH [data=real275 data.root=...]`.
# The network is rebuilt from the model config stored in the checkpoint (falls back to `model`).
defaults:
  - _self_
  - data: synthetic
  - model: agpose
  - loss: div_ocd
  - trainer: default
  - logger: csv
  - paths: default
  - hydra: default
  - recipe: demo
  - debug: null

task_name: eval
tags: [dev]
kpt: 96
K: 16
seed: 1
ckpt_path: ???
experiment_table: null
