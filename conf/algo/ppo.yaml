# @package _global_
# PPO (Schulman et al. 2017, clipped objective), a model-free baseline of the paper (sec. 6, Figs 8,
# 10-12; the paper ran TF2RL's defaults). The learner is the package's one PPO
# (torchrl_ramco/warmup/ppo.py PPOWarmup, RAMCO's warm-up agent too), trained by ModelFreeTrainer
# (trainers/model_free.py) for total_frames real steps. Its `algo` keys are PPOWarmup's arguments:
# `algo.lr=1e-3`. The values are TorchRL's sota-implementations/ppo/config_mujoco.yaml and
# ppo_mujoco.py; docs/baselines.md gives the source of each, TF2RL's where it differs, and what
# is not reproduced (observation normalisation by VecNorm). Sections not used: as algo/sac.yaml.
algorithm: ppo
algo:
  hidden_sizes: [64, 64]       # utils_mujoco.py: 2 x 64 tanh, orthogonal init
  lr: 3.0e-4                   # optim.lr
  lr_anneal_frames: ${total_frames}  # optim.anneal_lr: linear to 0 over the run
  frames_per_batch: 2048       # collector.frames_per_batch
  num_epochs: 10               # loss.ppo_epochs
  minibatch_size: 64           # loss.mini_batch_size
  clip_epsilon: 0.2            # loss.clip_epsilon
  gamma: 0.99                  # loss.gamma
  lmbda: 0.95                  # loss.gae_lambda
  entropy_coeff: 0.0           # loss.entropy_coef
  critic_coeff: 0.25           # loss.critic_coef
  max_grad_norm: null          # ppo_mujoco.py clips no gradient
  update_frames: 0             # RAMCO's warm-up update only
