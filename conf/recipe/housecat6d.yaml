# @package _global_
# The released code's HouseCat6D recipe (config/HouseCat6D/housecat6d.yaml): 224x224 crops, batches of 36, one
# pass over the training frames per epoch, 150 epochs, torch CyclicLR "triangular" 2e-5..5e-4 with a 14,250-step
# half cycle.
data:
  image_size: 224
  batch_size: 36
  num_mini_batch_per_epoch: null
  val_max_frames: 100          # the released code never validates while training: a cheap look every 10 epochs
trainer:
  max_epochs: 150
  check_val_every_n_epoch: 10
model:
  scheduler:
    mode: triangular
    step_size_up: 14250
