# @package _global_
# DDPG on 2 CPU cores (conf/algo/ddpg.yaml has TorchRL's SOTA values, quoted here): 10000 real steps
# (the shared quick preset's 1000 would all be random) and a random warm-up scaled with them.
total_frames: 10000        # paper 8e4
algo:
  init_random_frames: 1000 # 25000 (TF2RL 10000): more than the whole budget
model_free:
  eval_every: 2000         # none: the deterministic policy's return every 2000 steps
