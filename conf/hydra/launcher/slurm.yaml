# SLURM through the Hydra submitit launcher: one job per grid cell, one GPU each.
#   python -m agpose.train experiment=ablate_kpt -m hydra/launcher=slurm
#   python -m agpose.train experiment=ablate_kpt -m hydra/launcher=slurm hydra.launcher.partition=a100 \
#       hydra.launcher.account=myproj hydra.launcher.timeout_min=4320
# Needs the launchers extra: pip install -e ".[launchers]". The partition defaults to $SLURM_PARTITION,
# else "gpu". Job logs: <sweep dir>/.submitit/<job id>/; the run folders are the usual <sweep dir>/<job>/.
# Every key of submitit_slurm (qos, account, constraint, setup, additional_parameters, ...) is set the
# same way; sweeps/README.md has more.
defaults:
  - submitit_slurm
  - _self_

partition: ${oc.env:SLURM_PARTITION,gpu}
nodes: 1
tasks_per_node: 1
gpus_per_node: 1
cpus_per_task: 8          # data loading workers + main process
mem_gb: 48
timeout_min: 2880         # 48 h: the paper recipe (120k iterations) on one GPU, with margin
signal_delay_s: 120       # SIGUSR1 this long before the time limit
max_num_timeout: 0        # no requeue on timeout (resume by hand with ckpt_path=.../last.ckpt)
array_parallelism: 64     # at most this many grid cells at once
name: ${task_name}
setup: null               # shell lines run before the job, e.g. ["module load cuda", "source .venv/bin/activate"]
