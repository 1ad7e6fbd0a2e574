# Evaluate a checkpoint: `python -m agpose.eval ckpt_path=PATH [data=real275 data.root=...]`.
# The train config, with its logger (wandb offline, as in training; logger=csv for a CSV file). The network is
# rebuilt from the model config stored in the checkpoint (falls back to `model`); callbacks, `train` and `test`
# are not used.
defaults:
  - train
  - _self_

task_name: eval
# ckpt_path (null in train.yaml) is required: agpose.eval stops with an error line without it
# the rotation read out at test: regressed or keypoint_fit (model.net.test_rotation); null: the checkpoint's own
test_rotation: null
