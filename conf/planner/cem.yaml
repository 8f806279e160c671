# Risk-neutral baseline: the same planner with the cross-entropy method and the mean return
# (PETS-style trajectory sampling through the dropout model). Keys as in planner/cvar.yaml.
defaults:
  - risk_measure: mean      # risk-neutral; alpha 1 recorded in results.json (Mean takes no alpha)
  - _self_
name: cvar
planning_horizon: 5
optim_steps: 5
num_candidates: 200
num_particles: 10
discount: 0.95
shift_warm_start: true
warm_start_advance_state: true
optimizer:
  _target_: torchrl_ramco.optimizers.CEM
  std: null                 # null: a quarter of the box width (0.5 on the normalised box)
  elite_fraction: 0.1       # the original code's
  smoothing: 0.1
  box_handling: squash
  solution: mean
