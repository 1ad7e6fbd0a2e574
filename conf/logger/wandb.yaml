# Weights & Biases in offline mode: no account, no network. Runs land in <run>/wandb; upload later with
# `wandb sync <run>/wandb/offline-run-*`. Set offline=false (and log in) to stream instead.
wandb:
  _target_: lightning.pytorch.loggers.WandbLogger
  save_dir: ${paths.output_dir}
  offline: true
  project: agpose
  name: ${task_name}
  tags: ${tags}
  log_model: false
