# Evaluate a checkpoint: `python -m agpose.eval [ckpt_path=FILE_OR_RUN_DIR] [data=real275 data.root=...]`.
# The train config, with its logger (wandb offline, as in training; logger=csv for a CSV file). The network is
# rebuilt from the model config stored in the checkpoint (falls back to `model`); callbacks, `train` and `test`
# are not used.
defaults:
  - train
  - _self_

task_name: eval
# ckpt_path: a .ckpt file, or a run folder (its checkpoints/last.ckpt); null: the newest run under
# logs/train/runs/ that has a last.ckpt. The log and metrics.json (weights) say which file and how it was chosen.
# Weights chosen by a validation score on the split scored here are refused; true scores them (marked so).
allow_test_selected: false
# the rotation read out at test: regressed or keypoint_fit (model.net.test_rotation); null: the checkpoint's own
test_rotation: null
