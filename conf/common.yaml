# What every recipe shares (recipes/ramco.py: config.yaml; recipes/baselines.py: baselines.yaml):
# the component groups, the run flags, the RAMCOTrainer section (RAMCO, PETS and MBMF run through
# it), the baseline controllers and Hydra's run folders and logging. Every section maps to one
# factory in recipes/utils.py and its keys are that constructor's argument names (a typo fails
# at once). A primary config includes it first and adds its own groups after it.
defaults:
  - env: eidos
  - warmup: random
  - world_model: default
  - planner: cvar
  - logger: csv
  - _self_
  - override hydra/launcher: local

seed: 0
device: cpu           # any torch device string: cpu, cuda, cuda:1, mps
num_threads: 1        # torch intra-op threads; null: torch's default (use it on a big idle CPU)
# false: start a new run (outputs/<overrides>, then <overrides>,run=2, ...: a command line can be
# run again and again); true: continue the latest run of this command line; or the path of a run
# folder to continue.
resume: false
overwrite: false      # true: start the latest run of this command line (or hydra.run.dir) over
progress: true        # tqdm bars on warm-up, model fitting and controlled rollouts

# The RAMCO loop: RAMCOSettings fields (torchrl_ramco/trainers/settings.py) and, for
# baseline_episodes and max_episode_steps, RunContext fields (trainers/context.py).
trainer:
  warmup_frames: 2000          # paper: 2e4 (AntX); original code: 6e4 (Eidos)
  num_iterations: 3            # I of Algorithm 1
  rollouts_per_iteration: 2    # C: real controlled episodes per iteration (original: 2)
  baseline_episodes: 3         # real episodes of each baseline controller (not added to D)
  policy_updates: null         # gradient steps of the warm-up agent per iteration (null: its default)
  max_episode_steps: null      # null: the env's own episode length (100)
  exploration_noise: 0.0       # std of Gaussian noise on every executed planned action (paper: 0)

# Baseline controllers measured before the warm-up and reported next to RAMCO (summary table,
# results.json, episodes.csv, learning curve): random, zero (action), greedy_h1 (the planner
# below with horizon 1 on the true dynamics), oracle (the planner below on the true dynamics).
# null: the env's defaults, all four on Eidos (fully observed), random and zero on AntX, whose
# MuJoCo oracle costs 3.5-6 s per real step at the default planner (one particle; 0.6-0.8 ms
# per simulated step): opt in with baselines=[random,zero,greedy_h1,oracle].
baselines: null

hydra:
  job:
    chdir: false
    config:
      override_dirname:
        kv_sep: "="
        item_sep: ","
        exclude_keys: [resume, overwrite, progress]
  # Folders are named by the command-line overrides, so re-running a command with resume=true
  # finds its checkpoint: outputs/default, outputs/env=antx,warmup=sac, multirun/<time>/<overrides>
  # (names over 120 characters are cut and end in a hash). A command line run again gets the next
  # number: outputs/default,run=2 (recipes/folders.py).
  run:
    dir: ${run_folder:${hydra:job.override_dirname},${resume},${overwrite}}
  sweep:
    dir: multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${run_name:${hydra:job.override_dirname}}
  # Hydra's job logging: every log line of the run (recipe, trainer, warnings) goes to the console
  # as it is and to <run folder>/ramco.log with time and source.
  job_logging:
    formatters:
      plain:
        format: "%(message)s"
    handlers:
      console:
        formatter: plain
