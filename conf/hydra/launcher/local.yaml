# Local multirun in parallel processes (Hydra's joblib launcher). Raise n_jobs on a bigger machine;
# each job runs one RAMCO run (set OMP/torch threads accordingly).
defaults:
  - joblib
n_jobs: 2
