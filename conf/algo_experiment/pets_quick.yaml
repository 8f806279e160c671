# @package _global_
# PETS on 2 CPU cores (conf/algo/pets.yaml has the paper's values, quoted here):
planner:
  num_candidates: 100      # paper 500
  num_particles: 10        # paper 20
  optim_steps: 3           # paper 5
world_model:
  fit:
    batch_size: 256        # mbrl-lib pets_halfcheetah 32
    lr: 1.0e-3             # 2e-4
    epochs: 10             # 25
