# The paper's baselines: `python recipes/baselines.py algo=pets env=antx` (model-based: pets, mbmf,
# mbpo; model-free: sac, ppo, ddpg).
# The groups, run flags, trainer section and Hydra settings are recipes/ramco.py's (common.yaml);
# `algo` (pets, mbmf, mbpo, sac, ppo, ddpg) selects and overrides them with the algorithm's paper defaults. Presets:
#   experiment=smoke   seconds, every algorithm (shared smoke.yaml + optional algo_experiment/<algo>_smoke)
#   experiment=quick   CPU-sized (algo_experiment/<algo>_quick.yaml: each deviation stated there)
# Per-env values of an algorithm: algo_env/<algo>_<env>.yaml (PETS' horizon 30 on AntX).
defaults:
  - common
  - algo: pets
  - optional algo_env: ${algo}_${env}
  - _self_
  - experiment: null
  - optional algo_experiment: ${algo}_${experiment}

# Real-step budget of every algorithm (paper: 8e4, Figs 8 and 10-12), warm-up included; the loop
# stops after the first iteration that reaches it.
total_frames: 80000

# ModelFreeSettings fields (torchrl_ramco/trainers/settings.py) of the model-free baselines
# (algo=sac, ppo, ddpg); the model-based ones do not use them. Their learner's own arguments are
# the `algo` section of conf/algo/<algo>.yaml.
model_free:
  eval_every: null         # real steps between evaluations of the deterministic policy (phase=eval
                           # rows, not training steps) on a second env; null: none
  eval_episodes: 5         # episodes per evaluation (TorchRL's PPO and TF2RL: 5)
  eval_seed: null          # the eval env's seed before every evaluation; null: the run's seed
  checkpoint_every: 10000  # real steps between checkpoints (at the next episode's end)
