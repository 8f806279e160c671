# @package _global_
# recipes/ramco.py's defaults on AntX (`python recipes/ramco.py env=antx warmup=sac`), applied
# after common.yaml and before any experiment preset. Each value and what it measured against
# the paper's is in docs/antx.md.
trainer:
  warmup_frames: 20000     # paper sec. 6.2 (2e4 warm-up steps on AntX)
  num_iterations: 20       # 20 x C = 2 controlled episodes: 24000 real steps
world_model:
  frame: heading           # the torso's heading frame (paper: raw coordinates)
planner:
  alpha: 1.0               # the mean objective (paper: CVaR at alpha = 0.05)
