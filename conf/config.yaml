# RAMCO (Yu & Rosendo 2021), Algorithm 1. `python recipes/ramco.py` runs these defaults: a small but
# real run on Eidos-10 on CPU in a few minutes. The paper's values live in experiment/paper_*.yaml.
# Every section maps to one factory in recipes/utils.py and its keys are that constructor's
# argument names (a typo fails at once).
# The shared groups, run flags and Hydra settings are in common.yaml (recipes/baselines.py
# includes it too).
defaults:
  - common
  - optional ramco_env: ${env}   # per-env defaults of this recipe (ramco_env/antx.yaml)
  - optional ramco_env_warmup: ${env}_${warmup}   # per env and warm-up (ramco_env_warmup/antx_sac.yaml)
  - _self_
  - experiment: null   # presets in conf/experiment/ (paper_antx, ..., smoke) override the above
