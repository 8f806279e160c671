# @package _global_
# AntX as in the paper (sec. 5.1, 6.2; Fig. 8): 2e4 warm-up steps, then 8e4 real steps in total
# (300 iterations of C = 2 rollouts of 100 steps). Values the paper does not give come from the
# original code (shared/reference/original-implementation.md). Pick the warm-up: warmup=sac|ppo|random.
# About 12 s per real step in the original; here see docs/recipes.md for the cost.
defaults:
  - override /env: antx
trainer:
  warmup_frames: 20000
  num_iterations: 300
  rollouts_per_iteration: 2
  baseline_episodes: 10
world_model:
  hidden_sizes: [500, 500]
  dropout: 0.1
  frame: null             # raw coordinates as the paper (env=antx's default is heading)
  dtype: float32          # original: float64 (world_model.dtype=float64); docs/reproduction.md measures both
  fit:
    epochs: 50
    batch_size: 512
    lr: 1.0e-3
    input_noise: 0.01
    input_noise_scale: mean
  model_env:
    num_samples: 1           # K per imagined planning step (the original planned with K = 1)
    expected_num_samples: 5  # K of the warm start's moment-matched step (Eq. 12; original: 5)
  validation:
    horizons: [1, 5, 10, 50, 100]
    num_samples: 5
planner:
  planning_horizon: 10       # paper sec. 6.1 ("adopt a 10-step prediction"); original code: 5
  optim_steps: 5
  num_candidates: 500
  num_particles: 10
  alpha: 0.05               # env=antx's default is 1.0 (docs/antx.md)
  discount: 0.95
