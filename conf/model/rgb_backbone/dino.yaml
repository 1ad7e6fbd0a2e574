# @package model.net.rgb_backbone
# The released code's default image backbone: DINOv2 ViT-S/14, frozen (no gradient, eval mode), its pre-norm
# patch tokens resized to the crop and projected 384 -> 128. Use it at a crop that is a multiple of 14 (224:
# recipe=official); other crops are resized for the ViT. experiment=official_dino trains the released default.
_target_: agpose.models.dinov2.DinoV2Backbone
# dinov2: dinov2_vits14_pretrain.pth through torch.hub's cache (downloaded when online), or a file's path;
# without it the run stops at start. A random frozen ViT only as a smoke test: weights=null allow_random=true.
weights: dinov2
allow_random: false
if_missing: error  # a trainer.fast_dev_run smoke run sets random: a random frozen ViT when the file is not cached
out_dim: 128
