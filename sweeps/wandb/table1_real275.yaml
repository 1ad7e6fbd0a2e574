# Table 1: AG-Pose on REAL275, as a wandb sweep (see sweeps/table1_real275.md).
#   wandb login                                     # the runs stream to wandb (logger.wandb.offline=false)
#   wandb sweep sweeps/wandb/table1_real275.yaml             # creates the sweep, prints <entity>/agpose/<sweep id>
#   wandb agent <entity>/agpose/<sweep id>          # one agent per GPU, from the repo root; runs the grid
#   python -m agpose.tables logs/real275/wandb/<sweep id>   # the table, once the runs are done
# conf/experiment/real275.yaml has no grid, so this is one run; its only parameter is the seed
# (train.yaml's default; wandb needs a parameter). List more, e.g. [1, 2, 3], to repeat the run.
# Each run is `python -m agpose.train +experiment=real275 <parameters>` with its Hydra run folder at
# logs/real275/wandb/<sweep id>/<run id>: the whole sweep is one folder for agpose.tables.
program: src/agpose/train.py   # informational: the command below runs the module
project: agpose
name: table1_real275
method: grid
metric:
  name: test/mean/5deg2cm
  goal: maximize
parameters:
  seed:
    values: [1]
command:
  - ${env}
  - python
  - -m
  - agpose.train
  - +experiment=real275
  - logger.wandb.offline=false
  - hydra.run.dir=logs/${task_name}/wandb/${oc.env:WANDB_SWEEP_ID}/${oc.env:WANDB_RUN_ID}
  - ${args_no_hyphens}
