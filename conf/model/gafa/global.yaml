# @package model.net.gafa
# Table 6 'w/o Local': global stage only (parameter-matched MLP in place of the local stage)
_target_: agpose.models.gafa.GAFA
variant: global
dim: 256
K: ${K}
