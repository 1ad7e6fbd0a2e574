# @package _global_
# The released code's recipe: 224x224 crops, 40 samples per batch (30 CAMERA + 10 REAL with the 3:1 mix of
# data=camera_real), torch CyclicLR "triangular" 2e-5..5e-4 with a 20k half cycle (conf/model/agpose.yaml's
# rates and half cycle), 30 epochs of 4000 batches (120k iterations).
data:
  image_size: 224
  batch_size: 40
  num_mini_batch_per_epoch: 4000
  val_max_frames: 100         # the released code never validates while training: a cheap look every 5 epochs
trainer:
  max_epochs: 30
  check_val_every_n_epoch: 5  # trainer.check_val_every_n_epoch=1 data.val_max_frames=500 for a full curve
model:
  scheduler:
    mode: triangular
