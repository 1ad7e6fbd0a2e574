# @package model.net.gafa
# Table 6 'w/ vanilla attn': plain multi-head attention in place of the geometric aggregation
defaults:
  - full
  - _self_

block:
  _target_: agpose.models.gafa.VanillaAttentionBlock
