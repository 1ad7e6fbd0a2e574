# neither L_div nor a keypoint chamfer (Table 5): NOCS and pose losses only
defaults:
  - base
  - _self_

terms:
  cd:
    weight: 0.0
  div:
    weight: 0.0
