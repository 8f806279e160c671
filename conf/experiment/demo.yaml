# @package _global_
# `make demo`: Eidos-100, where the learned model matters (docs/reproduction.md, Fig. 11: the
# planner on the true reward with no model, H = 1, scores 44.6; on the untrained model 36.7;
# RAMCO after 1000 random steps 62.7; on the true dynamics 64.0). On Eidos-10 the reward alone
# nearly solves the task (greedy H = 1 61.9 against 62.7 on the true dynamics), so a demo there
# cannot show what the model is for. Sized to a few minutes on 2 CPU cores: the planner searches
# 100 candidates x 3 CMA-ES generations (the alpha study's quick planner) instead of 200 x 5.
defaults:
  - override /env: eidos100
trainer:
  warmup_frames: 1000
  num_iterations: 2
  rollouts_per_iteration: 2
  baseline_episodes: 2
planner:
  num_candidates: 100
  optim_steps: 3
