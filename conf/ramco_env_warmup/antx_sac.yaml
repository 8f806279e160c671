# @package _global_
# `env=antx warmup=sac`: SAC starts from 6e4 uniform-random frames and trains on the last 2e4 of
# the 8e4 warm-up frames (2e4 gradient steps, the cost of the paper's 2e4-frame SAC warm-up); a
# model fitted on fewer random frames does not plan a gait (docs/antx.md).
warmup:
  init_random_frames: 60000
