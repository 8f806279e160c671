# Risk-neutral baseline: the same planner with the cross-entropy method and the mean return
# (PETS-style trajectory sampling through the dropout model).
defaults:
  - cvar
  - _self_
optimizer: cem
risk_measure: mean
alpha: 1.0
