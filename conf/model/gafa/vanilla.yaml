# @package model.net.gafa
# Table 6 'w/ vanilla attn': plain multi-head attention in place of the geometric aggregation
_target_: agpose.models.gafa.GAFA
variant: vanilla
dim: 256
K: ${K}
