# @package model.net.gafa
# Table 6 'Full': two-stage GAFA, local (kNN neighbours) then global (all keypoints), the official GAFA_block.
# A variant is a block class (the contract of agpose.models.gafa.GAFABlock) named by block._target_; the other
# options of this folder inherit this file and change that.
_target_: agpose.models.gafa.GAFA
block:
  _target_: agpose.models.gafa.FullBlock
  _partial_: true
dim: ${dim}
K: ${K}
