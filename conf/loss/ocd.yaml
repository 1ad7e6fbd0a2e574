# L_ocd only (Table 5): no diversity loss
# The weights live once, in agpose.losses.PRESETS; override any of them here, e.g. loss.w_div=10.
_target_: agpose.losses.LossSet.preset
name: ocd
