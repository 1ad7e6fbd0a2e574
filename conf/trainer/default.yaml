# Lightning Trainer on whatever device is present. The training budget (epochs) comes from recipe/.
_target_: lightning.pytorch.Trainer
default_root_dir: ${paths.output_dir}
accelerator: auto
devices: 1
max_epochs: 30
check_val_every_n_epoch: 1
log_every_n_steps: 10
num_sanity_val_steps: 0
deterministic: false
# the data module draws each epoch's batches itself (official epoch semantics, also across ranks)
use_distributed_sampler: false
max_steps: -1
precision: 32-true
fast_dev_run: false
limit_train_batches: null
limit_val_batches: null
limit_test_batches: null
gradient_clip_val: null
accumulate_grad_batches: 1   # 2 with half of data.batch_size and twice data.num_mini_batch_per_epoch: the same steps
