# Random shooting MPC (MBMF, Nagabandi et al. 2018): num_candidates action sequences drawn
# uniformly in the box, the best one's first action executed; one generation, the mean return.
# Keys as in planner/cvar.yaml.
defaults:
  - risk_measure: mean
  - _self_
name: cvar
planning_horizon: 10
optim_steps: 1
num_candidates: 1000
num_particles: 1
discount: 1.0
shift_warm_start: false
warm_start_advance_state: false
optimizer:
  _target_: torchrl_ramco.optimizers.RandomShooting
  std: null                 # used only under box_handling=squash
  box_handling: project     # uniform in the box
  solution: best
