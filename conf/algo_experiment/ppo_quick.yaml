# @package _global_
# PPO on 2 CPU cores (conf/algo/ppo.yaml has TorchRL's SOTA values): 10000 real steps (the shared
# quick preset's 1000 are half an on-policy batch of 2048), the learning rate annealed over them.
total_frames: 10000        # paper 8e4
model_free:
  eval_every: 2048         # none: the deterministic policy's return after every batch
