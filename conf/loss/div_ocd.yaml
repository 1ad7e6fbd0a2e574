# L_div + L_ocd (the paper, Table 5 row 1): base.yaml as it is. The paper's literal diversity sum:
# loss.terms.div.form=paper loss.terms.div.weight=5.
defaults:
  - base
  - _self_
