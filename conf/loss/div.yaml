# L_div alone (Table 5): no keypoint chamfer
defaults:
  - base
  - _self_

terms:
  cd:
    weight: 0.0
