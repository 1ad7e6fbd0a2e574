# L_div only (Table 5): no keypoint chamfer
defaults:
  - base
  - _self_

chamfer: null
