# @package _global_
# One training and one validation batch, no checkpoints or logs: `python -m agpose.train debug=default`.
task_name: debug
trainer:
  fast_dev_run: true
  accelerator: cpu
data:
  num_workers: 0
