# @package model.net.gafa
# Table 6 'w/o Global': local stage only (parameter-matched MLP in place of the global stage)
defaults:
  - full
  - _self_

block:
  _target_: agpose.models.gafa.LocalOnlyBlock
