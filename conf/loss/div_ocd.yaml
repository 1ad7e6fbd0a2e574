# L_div + L_ocd (paper, Table 5 row 1): object-aware chamfer, the released code's diversity term; weights ocd 1,
# div 10, nocs 1, pose 0.3. The paper's literal diversity sum (weight 5): +loss.div_form=paper +loss.w_div=5.
# The weights live once, in agpose.losses.PRESETS; override any of them here, e.g. loss.w_div=10.
_target_: agpose.losses.LossSet.preset
name: div_ocd
