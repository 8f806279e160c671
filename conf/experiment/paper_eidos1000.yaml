# @package _global_
# Eidos-1000 as in the paper (sec. 5.2, 6.3; Fig. 12): 6e4 warm-up steps (original code), 8e4 real
# steps in total (100 iterations of C = 2 rollouts of 100 steps), 2000 model epochs per iteration.
defaults:
  - override /env: eidos1000
trainer:
  warmup_frames: 60000
  num_iterations: 100
  rollouts_per_iteration: 2
  baseline_episodes: 10
world_model:
  hidden_sizes: [500, 500]
  dropout: 0.1
  dtype: float32          # original: float64 (world_model.dtype=float64); docs/reproduction.md measures both
  fit:
    epochs: 2000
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
  planning_horizon: 10
  optim_steps: 5
  num_candidates: 500
  num_particles: 10
  alpha: 0.05
  discount: 0.95
