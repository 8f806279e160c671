# @package _global_
# Seconds-long model study (tiny net, 200 warm-up frames, 20-step episodes, 3 epochs), for
# checking an install and for tests/recipes/test_model_study.py:
#   python recipes/model_study.py model_study_experiment=smoke env=antx warmup=sac
study:
  warmup_frames: 200
  epoch_marks: [1, 2, 3]
  validation_episodes: 2
  validation_max_steps: 20
  fan_samples: 10
  fan_steps: 10
  fan_lines: 3
env:
  max_steps: 20
world_model:
  hidden_sizes: [16, 16]
  fit:
    epochs: 3
    batch_size: 64
  validation:
    horizons: [1, 5]
    num_samples: 2
progress: false
