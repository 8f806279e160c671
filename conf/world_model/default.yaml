# DropoutWorldModel arguments (observation/action dims come from the env specs); `name` selects
# the model and its model env in recipes/utils.py WORLD_MODELS (dropout: DropoutModelEnv).
name: dropout
hidden_sizes: [200, 200]   # paper/original: [500, 500] (experiment/paper_*)
dropout: 0.1               # original: keep-prob 0.9 on the inputs of every layer
activation: relu
reward_head: null          # null: learn a reward head only if the env has no reward_fn
dtype: float32             # original: float64
frame: null                # null: raw coordinates (Eq. 1); heading: the floating base's own frame (AntX)
# fit_world_model arguments, one call per iteration.
fit:
  epochs: 50               # original: 50 (AntX, Eidos-10), 200 (Eidos-100), 2000 (Eidos-1000)
  batch_size: 256          # original: 512
  lr: 1.0e-3
  weight_decay_l2: 0.0     # Eq. 5 lambda; the original code left it out
  input_noise: 0.0
  input_noise_scale: std
  holdout_fraction: 0.1
  early_stopping_patience: null
  update_normalizer: null  # null: fit the normaliser once, on the warm-up data (original)
  restore_best: true
  aggregated_fraction: null  # share of each epoch from the controlled rollouts (original: 0.5)
# multi_step_validation arguments (Eq. 7-8), on each iteration's controlled rollouts.
validation:
  horizons: [1, 5, 10, 50, 100]
  num_samples: 5
# DropoutModelEnv.from_env keyword arguments.
model_env:
  num_samples: 1            # dropout samples K per imagined planning step (Eq. 9; original: 1)
  expected_num_samples: 5   # K of the warm start's moment-matched step (Eq. 12; original: 5)
  termination_fn: null      # a TERMINATION_FNS name ends imagined particles (antx_flip: at a
                            # flip, a planning prior beyond the paper); null: the env's own rule
