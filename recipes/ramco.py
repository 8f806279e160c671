"""RAMCO (Yu & Rosendo 2021), Algorithm 1, end to end.

    python recipes/ramco.py                              # small real run on Eidos-10 (CPU, minutes)
    python recipes/ramco.py env=antx warmup=sac          # AntX with a SAC warm-up
    python recipes/ramco.py experiment=paper_antx        # the paper's setting
    python recipes/ramco.py -m planner.alpha=0.05,0.25,1.0 planner.planning_horizon=5,10
    python recipes/ramco.py resume=true                  # continue the latest run of this command

Reads top to bottom: config check, seed, env, warm-up agent, world model, planner, baselines,
trainer arguments (all built and checked, nothing written), then the run folder and logger,
the trainer, the loop. Every stage's factory is in recipes/utils.py (installed as
``torchrl_ramco_recipes.utils``), its config section in conf/, the run-folder policy in
recipes/folders.py.
"""

from __future__ import annotations

import logging
import random
import sys
from pathlib import Path
from typing import Any

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tqdm.contrib.logging import logging_redirect_tqdm

from torchrl_ramco_recipes import folders, outputs, utils

log = logging.getLogger("ramco")


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> float:
    logging.captureWarnings(True)  # warnings go to ramco.log and the console too
    hydra_cfg = HydraConfig.get()
    output_dir = Path(hydra_cfg.runtime.output_dir)
    # Check every value and build every component before any work (no real step, no file):
    # a bad value exits with status 2 and one message naming the key, and the folder Hydra
    # created for the run is removed again.
    try:
        cfg, run_dir, state = utils.resolve_resume(cfg, output_dir, list(hydra_cfg.overrides.task))
        utils.check_config(cfg)
        arguments = build_components(cfg)
    except utils.ConfigError as err:
        folders.remove_stub(output_dir)
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)

    # Only now the run folder: its config and the logger (TorchRL CSV / wandb offline / none),
    # continuing the logger's counters on resume; then the trainer (cheap: no real step).
    run_dir.mkdir(parents=True, exist_ok=True)
    if state is None:
        # The run's own config (Hydra's .hydra/config.yaml is rewritten by every invocation).
        OmegaConf.save(cfg, run_dir / utils.RUN_CONFIG)
    logger = utils.make_logger(cfg.logger, run_dir, state)
    if logger is not None and state is None:
        logger.log_hparams(OmegaConf.to_container(cfg, resolve=True))
    trainer = utils.make_trainer(arguments, logger, run_dir)

    # Algorithm 1, resumable: checkpoint after the warm-up and after every iteration.
    if state is not None:
        trainer.load_state_dict(state)
        utils.restore_global_rng(state)
        log.info("resuming %s after iteration %d", run_dir, trainer.iteration)
    else:
        log.info("run folder: %s", run_dir)
    with logging_redirect_tqdm():  # log lines above the progress bars, not through them
        trainer.train()

    results = outputs.write_outputs(trainer, cfg, run_dir)
    log.info("%s\nrun folder: %s", outputs.format_summary(results), run_dir)
    if logger is not None:
        logger.close()
    return results["iterations"][-1]["return_mean"]


def build_components(cfg: DictConfig) -> dict[str, Any]:
    """Seed, then env, warm-up agent, world model, planner, baselines: the trainer's arguments.

    Every constructor checks its arguments here; no real step is taken and no file written.
    """
    # Seed once, here; every component samples from its own generator (all checkpointed).
    if cfg.num_threads is not None:
        torch.set_num_threads(cfg.num_threads)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    random.seed(cfg.seed)
    generators = utils.make_generators(cfg.seed, cfg.device)

    # Real environment (shapes of everything below come from its specs).
    env = utils.build("env", utils.make_env, cfg.env, cfg.device)

    # Warm-up agent: collects D, then warm-starts the planner (Eq. 12) and keeps learning.
    agent = utils.build(
        "warmup",
        utils.make_warmup_agent,
        cfg.warmup,
        env,
        cfg.device,
        generators["warmup"],
        cfg.seed,
    )

    # MC-dropout world model and the imagined env built on it.
    world_model = utils.build(
        "world_model", utils.make_world_model, cfg.world_model, env, cfg.device
    )
    model_env = utils.build(
        "world_model.model_env",
        utils.make_model_env,
        cfg.world_model,
        env,
        world_model,
        generators["model_env"],
        keys={k: f"world_model.model_env.{k}" for k in cfg.world_model.get("model_env") or {}},
    )

    # Risk-aware planner (CVaR of the imagined returns, CMA-ES over action sequences).
    planner = utils.build(
        "planner", utils.make_planner, cfg.planner, model_env, agent, generators["planner"]
    )

    # Baselines RAMCO must beat: random and zero actions, the same planner on the true dynamics
    # (oracle) and greedy on it (horizon 1). Run before the warm-up, not added to D.
    baselines = utils.make_baselines(cfg, env, agent, generators)

    # The loop's settings (trainer section, model fit / validation), checked like the rest.
    return utils.trainer_arguments(cfg, env, world_model, planner, agent, baselines, generators)


if __name__ == "__main__":
    main()
