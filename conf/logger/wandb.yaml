# Weights & Biases in offline mode: no account, no network. Runs land in <run>/wandb; upload later with
# `wandb sync <run>/wandb/offline-run-*`. Set offline=false (and log in) to stream instead.
# name, group, id: null = set by agpose.loggers.wandb_run: the run's overrides as its name (kpt=32,model/gafa=local;
# task_name when none), its sweep as the group of a multirun, and the id kept in <run>/wandb_run.json on resume=
wandb:
  _target_: lightning.pytorch.loggers.WandbLogger
  save_dir: ${paths.output_dir}
  offline: true
  project: agpose
  name: null
  group: null
  id: null
  tags: ${tags}
  log_model: false
