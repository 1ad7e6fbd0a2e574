# The loss terms of agpose.losses.LossSet, once: each a term class (agpose.losses.LossTerm's contract) with
# its weight and options; weight 0 switches a term off. The other files of conf/loss/ are deltas on this one;
# change a term here for every loss set, or on the command line for one run (loss.terms.pose.weight=1.0).
# These values are Table 5's row 1 (L_div + L_ocd) as the released code computes it. A new term is one class
# (or function) and one entry here (weight 0 keeps it off until a run or a preset sets it).
_target_: agpose.losses.LossSet
_recursive_: false    # LossSet builds each term itself (its weight is not a constructor argument)
terms:
  cd:                 # keypoint chamfer: masked (L_ocd, object-aware, outliers beyond th2 masked) or not (L_ucd)
    _target_: agpose.losses.KeypointChamfer
    weight: 1.0
    masked: true
    th2: 0.1          # outlier distance of the object-aware mask (m)
  div:                # keypoint diversity L_div
    _target_: agpose.losses.KeypointDiversity
    weight: 10.0
    th: 0.01          # diversity margin (m)
    # official: the released code's hinge averaged over keypoint pairs (with weight 10), which produced the
    # paper's numbers; paper: the CVPR text's plain sum over pairs (with weight 5), 91 times larger at k=96
    # and 408 of a total loss of 409 at the start of the CPU demo (sweeps/results/rotation_cpu_budget)
    form: official
  nocs:
    _target_: agpose.losses.KeypointNOCS
    weight: 1.0
    beta: 0.1         # smooth-L1 beta
  pose:
    _target_: agpose.losses.PoseSize
    weight: 0.3
  recon:              # reconstruction and offset terms: only with the Reconstructor (model=agpose_official)
    _target_: agpose.losses.Reconstruction
    weight: 0.0
    masked: true      # the reconstruction chamfer uses the object-aware mask
    th2: 0.1
  delta:
    _target_: agpose.losses.ReconstructionOffsets
    weight: 0.0
domain_weights: null  # per-domain sample weights (e.g. [30, 10] for CAMERA:REAL), null = all 1
