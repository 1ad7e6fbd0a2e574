# L_div + L_ucd (Table 5): chamfer to all observed points, no outlier mask
defaults:
  - base
  - _self_

terms:
  cd:
    masked: false
