# @package planner
# CVaR of the loss -return over the worst ceil(alpha * M) particle returns (no Gaussian fit).
alpha: 0.05
risk_measure:
  _target_: torchrl_ramco.objectives.EmpiricalCVaR
  alpha: ${..alpha}
