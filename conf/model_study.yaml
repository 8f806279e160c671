# Figs 5-7 (paper sec. 6.1): how well RAMCO's dropout world model learns from the data of each
# warm-up agent. `python recipes/model_study.py` runs these defaults: the paper's values (1e5
# warm-up steps, the 500-500 network, 200 epochs, validation and fans at 20, 60 and 200 epochs).
# CPU-sized presets are in model_study_experiment/ (smoke: seconds; quick: the Fig. 5-7 sweep in
# about 2 hours on 2 cores). The env, warm-up and world-model groups are RAMCO's (conf/env,
# conf/warmup, conf/world_model): `env=antx warmup=sac`, `env=gym env.id=HalfCheetah-v5`.
defaults:
  - env: eidos
  - warmup: random
  - world_model: default
  - _self_
  - model_study_experiment: null
  - override hydra/launcher: local

seed: 0
device: cpu           # any torch device string: cpu, cuda, cuda:1, mps
num_threads: 1        # torch intra-op threads; null: torch's default
# false: a new run; refused (exit 2) if the folder already holds a run (finished or not) unless
# overwrite=true. true: skip a finished run of the same config (results.json), continue an
# unfinished one from its last checkpoint (after the data collection, after each epoch mark), or
# start a new one.
resume: false
overwrite: false      # true: start this command line's run over
progress: true        # tqdm bars on the warm-up collection and the model fit

study:
  warmup_frames: 100000        # paper: 1e5 steps of warm-up data per warm-up agent
  epoch_marks: [20, 60, 200]   # epochs after which Fig. 6's fan and Fig. 7's errors are taken
  validation_episodes: 10      # held-out episodes of a uniformly random policy (Eq. 7)
  validation_max_steps: 200    # cap on their length (null: the env's own; HalfCheetah's is 1000)
  fan_samples: 1000            # sampled open-loop predictions per fan (paper: 1000)
  fan_steps: 100               # steps of the fan (the longest validation episode, cut)
  fan_percentiles: [5, 25, 50, 75, 95]
  fan_lines: 20                # sampled predictions stored as lines (of fan_samples)

# The world model of the study: the paper's network, trained on states only (Eq. 5).
world_model:
  hidden_sizes: [500, 500]
  reward_head: false
  fit:
    epochs: 200                # total epochs (>= the last epoch mark)
    batch_size: 512            # original: 512
    # A fixed holdout split of the warm-up data, drawn once: FitResult.holdout_loss per epoch.
    holdout_fraction: 0.1
    restore_best: false        # the study trains continuously: required false
    early_stopping_patience: null  # required null (every epoch mark is reached)
  validation:
    horizons: [1, 5, 10, 50, 100]  # T_val of Fig. 7
    num_samples: 5                 # K of Eq. 8 (original: 5)

hydra:
  job:
    chdir: false
    config:
      override_dirname:
        kv_sep: "="
        item_sep: ","
        exclude_keys: [resume, overwrite, progress]
  # One folder per command line, named by its overrides: outputs/model_study/default,
  # outputs/model_study/env=antx,warmup=sac (names over 120 characters end in a hash).
  run:
    dir: outputs/model_study/${run_name:${hydra:job.override_dirname}}
  sweep:
    dir: multirun/model_study/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${run_name:${hydra:job.override_dirname}}
  job_logging:
    formatters:
      plain:
        format: "%(message)s"
    handlers:
      console:
        formatter: plain
