# @package _global_
# MBPO's part of experiment=smoke (seconds; the shared smoke.yaml sets 20-step episodes and the
# 2 x 16 model with one fit epoch): 100 real steps, 40 of them random, then a refit and a batch of
# rollouts every 20 steps (checkpoints at steps 60, 80 and 100), 2 SAC updates per step.
total_frames: 100
warmup:
  init_random_frames: 40
  hidden_sizes: [16, 16]
  batch_size: 32
world_model:
  ensemble_size: 3
  num_elites: 2
mbpo:
  model_train_freq: 20
  model_rollouts_per_step: 4
  epoch_length: 40
  updates_per_step: 2
