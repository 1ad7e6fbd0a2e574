# L_div only (Table 5): no keypoint chamfer
# The weights live once, in agpose.losses.PRESETS; override any of them here, e.g. loss.w_div=10.
_target_: agpose.losses.LossSet.preset
name: div
