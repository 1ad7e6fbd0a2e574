# L_ocd alone (Table 5): no diversity term
defaults:
  - base
  - _self_

terms:
  div:
    weight: 0.0
