# @package _global_
# recipes/ramco.py's defaults on AntX (`python recipes/ramco.py env=antx warmup=sac`), applied
# after common.yaml and before any experiment preset. Each value and what it measured against
# the paper's is in docs/antx.md.
trainer:
  warmup_frames: 80000     # paper: 2e4 warm-up + 6e4 controlled steps (8e4 in all, sec. 6.2)
  num_iterations: 15       # 15 x C = 2 controlled episodes: 83000 real steps in all
world_model:
  frame: heading           # the torso's heading frame (paper: raw coordinates)
  fit:
    epochs: 50             # per iteration, continuing the same model (paper/original: 50)
planner:
  alpha: 1.0               # the mean objective (paper: CVaR at alpha = 0.05)
