# Data-parallel training on several devices (GPUs; with accelerator=cpu, CPU processes over gloo).
defaults:
  - default
strategy: ddp
accelerator: auto
devices: 2
num_nodes: 1
sync_batchnorm: true
