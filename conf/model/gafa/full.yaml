# @package model.net.gafa
# two-stage GAFA: local (kNN neighbours) then global (all keypoints); the other options change `variant`
_target_: agpose.models.gafa.GAFA
variant: full
dim: ${dim}
K: ${K}
