# Table 6: GAFA variants, as a wandb sweep (see sweeps/table6_gafa.md).
#   wandb login                                     # the runs stream to wandb (logger.wandb.offline=false)
#   wandb sweep sweeps/wandb/table6_gafa.yaml             # creates the sweep, prints <entity>/agpose/<sweep id>
#   wandb agent <entity>/agpose/<sweep id>          # one agent per GPU, from the repo root; runs the grid
#   python -m agpose.tables logs/ablate_gafa/wandb/<sweep id>   # the table, once the runs are done
# The grid is hydra.sweeper.params of conf/experiment/ablate_gafa.yaml (model/gafa: full,none,global,local,vanilla);
# tests/test_sweeps.py keeps the two equal. Repeat each cell over seeds: add  seed: {values: [1, 2, 3]}
# Each run is `python -m agpose.train +experiment=ablate_gafa data=camera_real <parameters>` with its Hydra run folder at
# logs/ablate_gafa/wandb/<sweep id>/<run id>: the whole sweep is one folder for agpose.tables.
program: src/agpose/train.py   # informational: the command below runs the module
project: agpose
name: table6_gafa
method: grid
metric:
  name: test/mean/5deg2cm
  goal: maximize
parameters:
  model/gafa:
    values: [full, none, global, local, vanilla]
command:
  - ${env}
  - python
  - -m
  - agpose.train
  - +experiment=ablate_gafa
  - data=camera_real
  - logger.wandb.offline=false
  - hydra.run.dir=logs/${task_name}/wandb/${oc.env:WANDB_SWEEP_ID}/${oc.env:WANDB_RUN_ID}
  - ${args_no_hyphens}
