# @package _global_
# DDPG's part of experiment=smoke (seconds; the shared smoke.yaml sets 20-step episodes): 100 real
# steps, 40 of them random, 20 updates after every 20 steps, an evaluation every 50 steps and
# checkpoints at the episode ends after steps 40 and 80.
total_frames: 100
algo:
  hidden_sizes: [16, 16]
  batch_size: 32
  init_random_frames: 40
  frames_per_batch: 20
model_free:
  eval_every: 50
  eval_episodes: 2
  checkpoint_every: 40
