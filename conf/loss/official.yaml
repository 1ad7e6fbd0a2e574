# the released code's loss: unmasked chamfer 2, normalised diversity 10, nocs 2, pose 0.3, reconstruction 15, offsets 1 (needs the Reconstructor: model=agpose_official)
# The weights live once, in agpose.losses.PRESETS; override any of them here, e.g. loss.w_div=10.
_target_: agpose.losses.LossSet.preset
name: official
