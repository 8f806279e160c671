# @package _global_
# PETS on AntX: planning horizon 30 (PETS' half-cheetah and mbrl-lib's pets_halfcheetah).
planner:
  planning_horizon: 30
