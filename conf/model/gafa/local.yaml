# @package model.net.gafa
# Table 6 'w/o Global': local stage only (parameter-matched MLP in place of the global stage)
_target_: agpose.models.gafa.GAFA
variant: local
dim: 256
K: ${K}
