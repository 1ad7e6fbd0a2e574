# neither L_div nor a keypoint chamfer (Table 5): NOCS and pose losses only
defaults:
  - base
  - _self_

chamfer: null
diversity: false
