# @package model.net.gafa
# two-stage GAFA: local (kNN neighbours) then global (all keypoints)
_target_: agpose.models.gafa.GAFA
variant: full
dim: 256
K: ${K}
