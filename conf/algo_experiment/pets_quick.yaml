# @package _global_
# PETS on 2 CPU cores (conf/algo/pets.yaml has the paper's values, quoted here). Only the
# planner is smaller; the model fit keeps mbrl-lib's pets_halfcheetah values (25 epochs, batch
# 32, lr 2e-4): a faster fit (batch 256, 10 epochs) left the ensemble's 1-step error on Eidos-10
# 9 times larger (docs/baselines.md, "Why PETS and MBMF score what they score on Eidos-10").
planner:
  num_candidates: 100      # paper 500
  num_particles: 10        # paper 20
  optim_steps: 3           # paper 5
