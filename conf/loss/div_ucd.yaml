# L_div + L_ucd (Table 5): chamfer to all observed points, no outlier filter
# The weights live once, in agpose.losses.PRESETS; override any of them here, e.g. loss.w_div=10.
_target_: agpose.losses.LossSet.preset
name: div_ucd
