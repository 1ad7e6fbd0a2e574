# @package model.net.rgb_backbone
# PSP-ResNet-18 (the paper's and the released code's ResNet option), per-pixel features (B, 128, S, S).
_target_: agpose.models.psp_resnet.PSPResNet18
out_dim: 128
# the trunk's start: imagenet (torchvision's resnet18-5c106cde.pth, the file the released code loads, through
# torch.hub's cache: downloaded when online), the path of a torchvision-format file, or null (random weights)
pretrained: imagenet
if_missing: ${pretrained_if_missing}
