# Local multirun in parallel processes (Hydra's joblib launcher). Raise n_jobs on a bigger machine;
# each job is one run, RAMCO or a baseline (set OMP/torch threads accordingly).
defaults:
  - joblib
n_jobs: 2
