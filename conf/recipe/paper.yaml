# @package _global_
# The paper's recipe: 192x192 crops, batch 24, Adam, triangular2 cyclic LR 2e-5..5e-4 (half cycle 20k
# iterations, as the released code), 30 epochs of 4000 batches.
data:
  image_size: 192
  batch_size: 24
  num_mini_batch_per_epoch: 4000
trainer:
  max_epochs: 30
model:
  scheduler:
    mode: triangular2
    step_size_up: 20000
