# @package _global_
# CPU-sized run of a baseline (recipes/baselines.py): its deviations from the paper defaults of
# conf/algo/<algo>.yaml live in conf/algo_experiment/<algo>_quick.yaml, each stated there and in
# docs/baselines.md; shared here: a budget of 10 episodes of 100 steps (paper: 8e4 steps), no
# oracle planner baselines (random and zero only). With recipes/ramco.py: the same budget and
# baselines on RAMCO's defaults (already CPU-sized).
total_frames: 1000
baselines: [random, zero]
trainer:
  baseline_episodes: 3
progress: false
