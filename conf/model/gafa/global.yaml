# @package model.net.gafa
# Table 6 'w/o Local': global stage only (parameter-matched MLP in place of the local stage)
defaults:
  - full
  - _self_

block:
  _target_: agpose.models.gafa.GlobalOnlyBlock
