# @package _global_
# MBPO (Janner et al. 2019, "When to Trust Your Model", Alg. 2): SAC trained mostly on short
# branched rollouts of a probabilistic ensemble (7 members, 5 elites) started from real states.
# Its own loop (torchrl_ramco/trainers/mbpo.py MBPOTrainer), not RAMCOTrainer: the `trainer`
# section (but baseline_episodes / max_episode_steps, which run the random and zero `baselines`)
# and the `planner` group are not used. Sources of each value: Janner et
# al. 2019 appendix C (hyperparameter table) and their code's configs (mbpo/examples/config,
# mbpo/static), and mbrl-lib's mbpo configs (conf/algorithm/mbpo.yaml, conf/overrides/mbpo_*).
defaults:
  - override /world_model: ensemble
  - override /warmup: sac
algorithm: mbpo
# The SAC agent (SACWarmup, the package's one SAC): its replay buffer is D_env, its
# init_random_frames MBPO's initial random exploration, its batch_size the SAC minibatch.
warmup:
  hidden_sizes: [256, 256]     # MBPO's SAC (softlearning): 2 x 256 ReLU
  lr: 3.0e-4                   # actor, critics and temperature
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  init_random_frames: 5000     # MBPO's initial exploration (mbrl-lib initial_exploration_steps)
  buffer_size: ${total_frames} # D_env keeps every real step (MBPO's pool of 1e6 exceeds its runs)
  # frames_per_batch and utd_ratio are the RAMCO warm-up's: MBPO steps the agent one real step at
  # a time and takes mbpo.updates_per_step gradient steps itself.
world_model:
  ensemble_size: 7             # MBPO: 7 networks ...
  num_elites: 5                # ... of which the 5 best on the holdout set propagate
  hidden_sizes: [200, 200, 200, 200]  # MBPO's construct_model: 4 x 200 swish
  activation: silu
  fit:
    epochs: 200                # a cap (ours): MBPO has none and stops by patience (below)
    batch_size: 256            # MBPO (bnn.train batch_size=256), mbrl-lib model_batch_size
    lr: 1.0e-3                 # MBPO's Adam (mbrl-lib's per-env values: 3e-4 ... 1e-3)
    weight_decay_l2: null      # PETS' per-layer decays (2.5e-5 ... 1e-4), as MBPO's model
    holdout_fraction: 0.2      # MBPO holdout_ratio 0.2, mbrl-lib validation_ratio 0.2
    early_stopping_patience: 5 # MBPO max_epochs_since_update 5 (1 % improvement rule)
    update_normalizer: true    # the normaliser follows the growing D_env
    restore_best: true
# MBPOSettings fields (torchrl_ramco/trainers/settings.py); the recipe adds total_frames and
# world_model.fit, the components (env, model, agent, reward_fn: the env's known one, else the
# model's reward head; termination_fn: the env's, if any) and the RunContext.
mbpo:
  model_train_freq: 250        # refit the ensemble every 250 real steps
  rollout_freq: null           # null: with every refit, 250 x 400 = 1e5 rollouts (MBPO's code)
  model_rollouts_per_step: 400 # M = 400 per real step (MBPO appendix C; rollout_batch_size 1e5)
  rollout_length: 1            # k = 1 (MBPO's HalfCheetah and InvertedPendulum)
  # Optional linear schedule [min_epoch, max_epoch, min_length, max_length], e.g. MBPO's
  # Hopper [20, 100, 1, 15], Ant [20, 100, 1, 25]; null: rollout_length throughout.
  rollout_schedule: null
  epoch_length: 1000           # real steps per epoch
  retain_epochs: 1             # D_model keeps the last epoch's rollouts (model_retain_epochs 1)
  updates_per_step: 20         # G = 20 SAC gradient steps per real step
  real_ratio: 0.05             # 5 % of each SAC minibatch from D_env, 95 % from D_model
