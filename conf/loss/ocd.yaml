# L_ocd only (Table 5): no diversity loss
defaults:
  - base
  - _self_

diversity: false
