# @package model.net.gafa
# Table 6 'w/o GAFA': parameter-matched MLPs in place of GAFA
defaults:
  - full
  - _self_

block:
  _target_: agpose.models.gafa.MLPBlock
