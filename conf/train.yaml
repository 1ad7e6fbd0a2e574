# Main training config: `python -m agpose.train` trains on the synthetic data (generated on first use),
# evaluates on its held-out instances and writes metrics.json in the run folder.
defaults:
  - _self_
  - data: synthetic
  - model: agpose
  - loss: div_ocd
  - trainer: default
  - logger: wandb
  - callbacks: default
  - paths: default
  - hydra: default
  - recipe: demo        # the training budget: demo (CPU, 11-15 min), paper, official
  - experiment: null    # experiment=NAME: one of conf/experiment/ (a paper table or a main run; experiment= works too)
  - debug: null

task_name: train
tags: [dev]
# the ablation values of the paper (Tables 4 and 7), interpolated into the model
kpt: 96
K: 16
# every augmentation switch, of the data and of the network (training frames only; test frames never are)
augment:
  points: true        # the network's online point augmentation: rotation (range: model.net.augmentation), scale, shift
  point_noise: true   # data: clipped Gaussian noise on the sampled points
  color_jitter: true  # data: colour jitter of the RGB crop
  image_noise: true   # data: the official image noise (sized by the released code for its 224-px crops); an integer C:
                      # the same noise sized for C-px crops and scaled to this crop (blur lengths, sigmas x image_size/C)
# the ImageNet ResNet start when its file is not in torch.hub's cache: error (download it, or stop at start with
# one line naming the file) or random (start from random weights and say so in the log: the CPU recipes)
pretrained_if_missing: error
# the feature width C of the network (F_obj, keypoint features, GAFA, heads), interpolated into conf/model/
dim: 256
seed: 1
# float32 matmuls on GPU (torch.set_float32_matmul_precision): high = TF32 tensor cores on Ampere and later
# (10 mantissa bits in the products; NVIDIA quotes several times the float32 matmul throughput on A100, not yet
# measured here: benchmarks/), highest = plain float32, as the released code (torch 1.12) trains and as
# experiment=official* sets it; medium also allows bf16 products. No effect on CPU.
matmul_precision: high
# resume training from this checkpoint (e.g. .../checkpoints/last.ckpt)
ckpt_path: null
train: true
test: true
# which paper table a run belongs to (set by the experiment files; read by agpose.tables)
experiment_table: null
