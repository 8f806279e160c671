"""RAMCO (Yu & Rosendo 2021), Algorithm 1, end to end.

    python recipes/ramco.py                              # small real run on Eidos-10 (CPU, minutes)
    python recipes/ramco.py env=antx warmup=sac          # AntX with a SAC warm-up
    python recipes/ramco.py experiment=paper_antx        # the paper's setting
    python recipes/ramco.py -m planner.alpha=0.05,0.25,1.0 planner.planning_horizon=5,10
    python recipes/ramco.py resume=true                  # continue the latest run of this command

The run: config check, seed, env, warm-up agent, world model, planner, baselines, the
trainer's settings and context (all built and checked, nothing written:
``components.build_components``, which recipes/baselines.py shares for PETS and MBMF), then the
run folder and logger, the trainer, the loop, the outputs: the one orchestration of every
training recipe, ``command.run_command``. Every stage's factory is in recipes/utils.py
(installed as ``torchrl_ramco_recipes.utils``), their assembly into a run in
recipes/components.py, its config section in conf/, the run-folder policy in
recipes/folders.py.
"""

from __future__ import annotations

import logging

import hydra
from omegaconf import DictConfig

from torchrl_ramco_recipes import command, components, resume  # command registers the resolvers

log = logging.getLogger("ramco")

#: RAMCO's run for ``command.run_command`` (Algorithm 1, resumable: a checkpoint after the
#: warm-up and after every iteration).
RECIPE = command.Recipe(
    log=log,
    run_config=resume.RUN_CONFIG,
    build=components.build_components,
    started=lambda cfg, run_dir: f"run folder: {run_dir}",
    resumed=lambda trainer: f"after iteration {trainer.iteration}",
)


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> float:
    """The run of the command line; returns the last iteration's mean return (for sweeps)."""
    results = command.run_command(cfg, RECIPE)
    return results["details"]["iterations"][-1]["return_mean"]


if __name__ == "__main__":
    main()
