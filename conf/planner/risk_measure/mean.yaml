# @package planner
# Risk-neutral: the mean particle return (PETS, MBMF). alpha = 1 is only recorded (results.json).
alpha: 1.0
risk_measure:
  _target_: torchrl_ramco.objectives.Mean
