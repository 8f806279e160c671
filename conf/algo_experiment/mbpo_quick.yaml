# @package _global_
# MBPO on 2 CPU cores (conf/algo/mbpo.yaml has the paper's values, quoted here), with the shared
# quick budget of 1000 real steps (experiment/quick.yaml). The rollout, SAC and model sizes are
# those of tests/trainers/test_baselines_slow.py, where MBPO beats SAC on Pendulum-v1.
warmup:
  init_random_frames: 200      # 5000 (more than the whole budget): 2 random episodes
  hidden_sizes: [128, 128]     # 2 x 256
world_model:
  hidden_sizes: [128, 128, 128]  # 4 x 200 (still 7 members, 5 elites)
  fit:
    epochs: 50                 # cap 200 (patience 5 ends most fits earlier)
mbpo:
  model_rollouts_per_step: 100 # 400
  updates_per_step: 10         # 20
