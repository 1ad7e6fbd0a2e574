# @package _global_
# Top-level values that the released network preset (conf/model/agpose_official.yaml) changes: the neighbour
# counts of its two GAFA blocks. A command-line K=... still wins (e.g. K=[8,16], or K=8 for both blocks).
K: [16, 32]
