# The paper's model-based baselines (issue 10): `python recipes/baselines.py algo=pets env=antx`.
# The groups, run flags, trainer section and Hydra settings are recipes/ramco.py's (common.yaml);
# `algo` (pets, mbmf) selects and overrides them with the algorithm's paper defaults. Presets:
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
