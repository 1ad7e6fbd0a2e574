# Every argument of agpose.losses.LossSet, once. The other files of conf/loss/ are deltas on this one;
# change a weight here for every loss set, or on the command line for one run (loss.w_pose=1.0).
# These values are Table 5's row 1 (L_div + L_ocd) as the released code computes it.
_target_: agpose.losses.LossSet
chamfer: ocd          # keypoint chamfer L_cd: ocd (object-aware, outliers masked), ucd (all points) or null
diversity: true       # keypoint diversity L_div
# official: the released code's hinge averaged over keypoint pairs (with w_div 10), which produced the paper's
# numbers; paper: the CVPR text's plain sum over pairs (with w_div 5), 91 times larger at k=96 and 408 of a
# total loss of 409 at the start of the CPU demo (sweeps/results/rotation_cpu_budget)
div_form: official
w_cd: 1.0
w_div: 10.0
w_nocs: 1.0
w_pose: 0.3
w_recon: 0.0          # reconstruction and offset terms: only with the Reconstructor (model=agpose_official)
w_delta: 0.0
th1: 0.01             # diversity margin (m)
th2: 0.1              # outlier distance of the object-aware mask (m)
nocs_beta: 0.1        # smooth-L1 beta of the NOCS loss
recon_masked: true    # the reconstruction chamfer uses the object-aware mask
domain_weights: null  # per-domain sample weights (e.g. [30, 10] for CAMERA:REAL), null = all 1
