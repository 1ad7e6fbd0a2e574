# @package model.net.gafa
# Table 6 'w/o GAFA': parameter-matched MLPs in place of GAFA
_target_: agpose.models.gafa.GAFA
variant: none
dim: 256
K: ${K}
