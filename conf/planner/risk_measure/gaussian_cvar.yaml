# @package planner
# CVaR of the loss -return under a Gaussian fit of the M particle returns (Eq. 2, 10): RAMCO's.
# planner.alpha is the level (sweep it: planner.alpha=0.05,0.25,1.0); the measure reads it.
alpha: 0.05
risk_measure:
  _target_: torchrl_ramco.objectives.GaussianCVaR
  alpha: ${..alpha}
