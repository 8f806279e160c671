# @package _global_
# The paper's model study (sec. 6.1): the values of conf/model_study.yaml, stated here so that a
# sweep can name its scale (model_study_experiment=smoke|quick|paper). 1e5 warm-up steps per
# warm-up agent, the 500-500 network, 200 epochs, fans of 1,000 samples at 20, 60, 200 epochs.
study:
  warmup_frames: 100000
  epoch_marks: [20, 60, 200]
  fan_samples: 1000
world_model:
  hidden_sizes: [500, 500]
  fit:
    epochs: 200
