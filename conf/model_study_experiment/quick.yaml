# @package _global_
# CPU-sized model study: the Fig. 5-7 sweep (6 envs x 3 warm-ups x 3 seeds, 54 runs; the random
# warm-up runs give Figs 6 and 7) in about 2 hours on 2 cores (two runs at a time, one thread
# each; the per-run times measured are in docs/world_model.md). Paper values but two: 5,000
# warm-up steps (paper: 1e5), validation episodes of at most 100 steps (HalfCheetah's own are
# 1000) and 200 fan samples (paper: 1000). The network (500-500), the 200 epochs and the marks
# 20, 60, 200 are the paper's.
study:
  warmup_frames: 5000
  validation_max_steps: 100
  fan_samples: 200
progress: false
