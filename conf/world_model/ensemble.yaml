# GaussianEnsembleWorldModel arguments (PETS, Chua et al. 2018; MBPO, Janner et al. 2019): E
# Gaussian MLPs on normalised deltas with learned log-variance bounds; `name` selects the model and
# its model env (EnsembleModelEnv) in recipes/utils.py WORLD_MODELS. Dims come from the env specs.
name: ensemble
ensemble_size: 5                  # PETS: 5 (MBPO: 7)
hidden_sizes: [200, 200, 200, 200]
activation: silu                  # PETS' swish
reward_head: null                 # null: learn a reward head only if the env has no reward_fn
num_elites: null                  # null: every member propagates (PETS); MBPO keeps 5 of 7
min_logvar: -10.0
max_logvar: 0.5
dtype: float32
# fit_world_model arguments (GaussianEnsembleLoss: NLL + bound penalty + per-layer weight decay;
# one bootstrap per member), one call per iteration. mbrl-lib's pets_halfcheetah: 25 epochs,
# batch 32, no validation split, lr 2e-4.
fit:
  epochs: 25
  batch_size: 32
  lr: 2.0e-4
  weight_decay_l2: null           # null: PETS' per-layer decays (2.5e-5 ... 1e-4)
  holdout_fraction: 0.0           # no holdout split (PETS, mbrl-lib): no early stop, all epochs
  early_stopping_patience: auto
  update_normalizer: true         # refit the normaliser on all of D before each fit (mbrl-lib)
  restore_best: true
# multi_step_validation arguments (Eq. 7-8) on each iteration's controlled rollouts (mixture of
# the elites' Gaussians).
validation:
  horizons: [1, 5, 10, 50, 100]
  num_samples: 5
# EnsembleModelEnv.from_env keyword arguments.
model_env:
  propagation: tsinf              # one member per particle for the whole rollout (PETS' TS-inf)
  sample: true                    # draw from each member's Gaussian (aleatoric noise)
  termination_fn: null            # a TERMINATION_FNS name ends imagined particles (antx_flip)
