# CVaRPlanner (Eq. 2, 9-12), built by recipes' make_planner: `name` picks the planner class from
# torchrl_ramco's PLANNERS registry; `optimizer` and `risk_measure` are objects built with
# Hydra's `_target_` (any Optimizer / RiskMeasure class, yours included); every other key is a
# constructor argument. Smaller than the paper (N=500, G=5, H=5, M=10: experiment/paper_*) so
# that the default run finishes in minutes on a laptop CPU.
# planner/risk_measure (a group: gaussian_cvar, empirical_cvar, mean) sets risk_measure and alpha,
# the CVaR level (Eq. 2) the measure reads; sweep it with planner.alpha=0.05,1.0.
defaults:
  - risk_measure: gaussian_cvar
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
  _target_: torchrl_ramco.optimizers.CMAES
  covariance: null          # null: the class default (CMAES full, SepCMAES diagonal)
  sigma: null               # null: a quarter of the box width (0.5 on the normalised box)
  box_handling: squash      # unbounded search scored at the clip onto the box (docs/planner.md)
  solution: mean            # the final mean, re-scored (best: the best evaluated candidate)
