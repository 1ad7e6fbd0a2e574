# Table 2: AG-Pose on CAMERA25, as a wandb sweep (see sweeps/table2_camera25.md).
#   wandb login                                     # the runs stream to wandb (logger.wandb.offline=false)
#   wandb sweep sweeps/wandb/table2_camera25.yaml             # creates the sweep, prints <entity>/agpose/<sweep id>
#   wandb agent <entity>/agpose/<sweep id>          # one agent per GPU, from the repo root; runs the grid
#   python -m agpose.tables logs/camera25/wandb/<sweep id>   # the table, once the runs are done
# conf/experiment/camera25.yaml has no grid, so this is one run; its only parameter is the seed
# (train.yaml's default; wandb needs a parameter). List more, e.g. [1, 2, 3], to repeat the run.
# Each run is `python -m agpose.train +experiment=camera25 <parameters>` with its Hydra run folder at
# logs/camera25/wandb/<sweep id>/<run id>: the whole sweep is one folder for agpose.tables.
program: src/agpose/train.py   # informational: the command below runs the module
project: agpose
name: table2_camera25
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
  - +experiment=camera25
  - logger.wandb.offline=false
  - hydra.run.dir=logs/${task_name}/wandb/${oc.env:WANDB_SWEEP_ID}/${oc.env:WANDB_RUN_ID}
  - ${args_no_hyphens}
