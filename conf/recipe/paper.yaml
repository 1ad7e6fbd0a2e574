# @package _global_
# The paper's recipe: 192x192 crops, batch 24, Adam, triangular2 cyclic LR 2e-5..5e-4 with a 20k half cycle
# (as the released code), 30 epochs of 4000 batches. Crop, batch and schedule are the defaults of
# conf/data/base.yaml and conf/model/agpose.yaml; this file sets what differs from them.
data:
  num_mini_batch_per_epoch: 4000  # the synthetic data default to one pass over the frames
trainer:
  max_epochs: 30
