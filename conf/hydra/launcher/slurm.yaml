# SLURM cluster through Hydra's submitit launcher: python recipes/ramco.py -m hydra/launcher=slurm
# planner.alpha=0.05,0.25,1.0 hydra.launcher.partition=<yours>, or python recipes/baselines.py -m
# hydra/launcher=slurm algo=sac,ppo,ddpg seed=0,1,2. Every job is one run (RAMCO or a baseline).
defaults:
  - submitit_slurm
timeout_min: 240
cpus_per_task: 8
gpus_per_node: 0
tasks_per_node: 1
mem_gb: 16
nodes: 1
partition: null
array_parallelism: 64
