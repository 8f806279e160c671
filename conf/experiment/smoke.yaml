# @package _global_
# Seconds-long run of every stage (tiny nets, frames, planner; 20-step episodes), for checking an
# install and for the recipe tests: python recipes/ramco.py experiment=smoke env=antx warmup=sac
trainer:
  warmup_frames: 200
  num_iterations: 1
  rollouts_per_iteration: 1
  baseline_episodes: 1
env:
  max_steps: 20
world_model:
  hidden_sizes: [16, 16]
  fit:
    epochs: 1
    batch_size: 64
  validation:
    horizons: [1, 5]
    num_samples: 2
planner:
  planning_horizon: 2
  optim_steps: 1
  num_candidates: 8
  num_particles: 2
progress: false
