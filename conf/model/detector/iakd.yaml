# @package model.net.detector
# Instance-adaptive keypoint detector (official: 4 pre-norm attention blocks; the paper's single post-norm
# step is num_blocks=1 norm_first=false self_attention=false ffn=false).
_target_: agpose.models.detectors.IAKD
kpt: ${kpt}
dim: ${dim}
num_blocks: 4
heads: 4
ffn_dim: 256
temperature: 0.1
norm_first: true
self_attention: true
ffn: true
