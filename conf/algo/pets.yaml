# @package _global_
# PETS (Chua et al. 2018): a probabilistic ensemble (5 x 4x200 SiLU, Gaussian NLL), trajectory
# sampling TS-inf with 20 particles, CEM over action sequences (population 500, 10 % elites,
# 5 iterations, smoothing 0.1, shifted warm start) on the mean undiscounted return; one random
# episode first, then the model is retrained after every episode. Runs through RAMCOTrainer.
# Planning horizon: 10 here (Eidos: RAMCO's own horizon, paper sec. 6.1), 30 on AntX
# (algo_env/pets_antx.yaml, PETS' half-cheetah). RAMCO's risk measure on this ensemble:
# planner/risk_measure=gaussian_cvar (one override; planner.alpha=... sets the level).
defaults:
  - override /world_model: ensemble
  - override /planner: cem
  - override /warmup: random
algorithm: pets
trainer:
  warmup_frames: null          # null: one episode of max_episode_steps (PETS' one random trial)
  num_iterations: null         # until total_frames real steps
  rollouts_per_iteration: 1    # retrain after every episode
  policy_updates: 0            # the random warm-up has no policy to update
planner:
  planning_horizon: 10
  optim_steps: 5
  num_candidates: 500
  num_particles: 20
  discount: 1.0                # PETS sums rewards undiscounted
  shift_warm_start: true
  optimizer:
    std: null                  # a quarter of the box width (PETS' initial variance (ub-lb)^2/16)
    elite_fraction: 0.1
    smoothing: 0.1             # PETS' alpha
    box_handling: project      # samples truncated to the box (PETS truncates its normal)
    solution: mean
