# @package _global_
# DDPG (Lillicrap et al. 2015), a model-free baseline of the paper (sec. 6, Figs 8, 10-12; the
# paper ran TF2RL's defaults). The learner is torchrl_ramco/warmup/ddpg.py DDPGWarmup (also a
# RAMCO warm-up agent: warmup=ddpg), trained by ModelFreeTrainer (trainers/model_free.py) for
# total_frames real steps. Its `algo` keys are DDPGWarmup's arguments: `algo.lr_actor=1e-3`. The
# values are TorchRL's sota-implementations/ddpg/config.yaml with its `noise_type: gaussian`
# option (TorchRL's default is OU noise; TF2RL's is this Gaussian); docs/baselines.md gives the
# source of each and TF2RL's where it differs. Sections not used: as algo/sac.yaml.
algorithm: ddpg
algo:
  hidden_sizes: [256, 256]     # network.hidden_sizes, ReLU (TF2RL: 400, 300)
  lr_actor: 3.0e-4             # optim.lr (TF2RL: 1e-3)
  lr_critic: 3.0e-4            # optim.lr (TF2RL: 1e-3)
  weight_decay: 1.0e-4         # optim.weight_decay (TF2RL: none)
  batch_size: 256              # optim.batch_size (TF2RL examples: 100)
  gamma: 0.99                  # optim.gamma
  tau: 0.005                   # optim.target_update_polyak 0.995
  sigma_init: 0.1              # noise_type gaussian: N(0, 0.1^2), constant (TF2RL sigma 0.1)
  sigma_end: 0.1
  annealing_num_steps: 1000    # unused while sigma_end == sigma_init
  init_random_frames: 25000    # collector.init_random_frames (TF2RL n_warmup 1e4)
  frames_per_batch: 1000       # collector.frames_per_batch
  utd_ratio: 1.0               # optim.utd_ratio
  buffer_size: ${total_frames} # keeps every real step (TorchRL's 1e6 exceeds the runs)
