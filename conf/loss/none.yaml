# neither L_div nor a keypoint chamfer (Table 5): NOCS and pose losses only
# The weights live once, in agpose.losses.PRESETS; override any of them here, e.g. loss.w_div=10.
_target_: agpose.losses.LossSet.preset
name: none
