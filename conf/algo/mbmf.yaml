# @package _global_
# MBMF, the model-based part (Nagabandi et al. 2018): a deterministic MLP (2 x 500 ReLU, MSE on
# normalised deltas: DropoutWorldModel with dropout 0, whose loss is then the SSE of Eq. 5),
# random-shooting MPC (1000 candidates, horizon 10, the best sequence's first action), random
# data first, then data aggregation with retraining each iteration. Runs through RAMCOTrainer.
defaults:
  - override /world_model: default
  - override /planner: random_shooting
  - override /warmup: random
algorithm: mbmf
trainer:
  warmup_frames: 20000         # random steps (RAMCO's AntX warm-up; the MBMF paper's is per task)
  num_iterations: null         # until total_frames real steps
  rollouts_per_iteration: 2    # aggregated MPC episodes per iteration (RAMCO's C)
  policy_updates: 0
world_model:
  hidden_sizes: [500, 500]
  dropout: 0.0
  activation: relu
  fit:
    epochs: 60                 # Nagabandi et al.: 60 epochs, batch 512, Adam 1e-3
    batch_size: 512
    lr: 1.0e-3
    weight_decay_l2: 0.0
    update_normalizer: true    # statistics of the aggregated data at every iteration
  model_env:
    mode: mean                 # deterministic: no dropout mask
    num_samples: 1
    expected_num_samples: 1
