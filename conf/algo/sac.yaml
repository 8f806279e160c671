# @package _global_
# SAC (Haarnoja et al. 2018), a model-free baseline of the paper (sec. 6, Figs 8, 10-12; the paper
# ran TF2RL's defaults). The learner is the package's one SAC (torchrl_ramco/warmup/sac.py
# SACWarmup, RAMCO's warm-up agent too), trained by ModelFreeTrainer (trainers/model_free.py) for
# total_frames real steps. Its `algo` keys are SACWarmup's arguments: `algo.lr=1e-3`. The values
# are TorchRL's sota-implementations/sac/config.yaml; docs/baselines.md gives the source of each
# and TF2RL's where it differs. The `warmup`, `world_model`, `planner` and `trainer` sections are
# not used (`trainer.baseline_episodes` / `max_episode_steps` are: the random and zero baselines).
algorithm: sac
algo:
  hidden_sizes: [256, 256]     # network.hidden_sizes, ReLU
  lr: 3.0e-4                   # optim.lr (actor, critics, temperature)
  batch_size: 256              # optim.batch_size
  gamma: 0.99                  # optim.gamma
  tau: 0.005                   # optim.target_update_polyak 0.995
  alpha_init: 1.0              # optim.alpha_init (learned temperature, target entropy -|A|)
  init_random_frames: 25000    # collector.init_random_frames (TF2RL n_warmup 1e4)
  frames_per_batch: 1000       # collector.frames_per_batch: 1000 updates after every 1000 steps
  utd_ratio: 1.0               # optim.utd_ratio
  buffer_size: ${total_frames} # keeps every real step (TorchRL's 1e6 exceeds the runs)
