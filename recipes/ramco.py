"""RAMCO (Yu & Rosendo 2021), Algorithm 1, end to end.

    python recipes/ramco.py                              # small real run on Eidos-10 (CPU, minutes)
    python recipes/ramco.py env=antx warmup=sac          # AntX with a SAC warm-up
    python recipes/ramco.py experiment=paper_antx        # the paper's setting
    python recipes/ramco.py -m planner.alpha=0.05,0.25,1.0 planner.planning_horizon=5,10
    python recipes/ramco.py resume=true                  # continue the run of this command line

Reads top to bottom: config check, logger, seed, env, warm-up agent, world model, planner,
baselines, loop.
Every stage's factory is in recipes/utils.py, its config section in conf/.
"""

from __future__ import annotations

import hashlib
import os
import random
import sys
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

# recipes/utils.py sits next to this file; launchers that start fresh interpreters (submitit)
# find it through PYTHONPATH, which their jobs inherit.
_HERE = str(Path(__file__).resolve().parent)
sys.path.insert(0, _HERE)
os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (_HERE, os.environ.get("PYTHONPATH")) if p)
import outputs  # noqa: E402
import utils  # noqa: E402


def run_name(overrides: str) -> str:
    """Folder name of a run from its overrides: "default" if none, hashed if too long."""
    name = overrides.replace("/", "_") or "default"
    if len(name) > 120:
        name = f"{name[:100]}-{hashlib.sha1(name.encode()).hexdigest()[:8]}"
    return name


def run_folder(overrides: str, resume: bool | str | None) -> str:
    """Hydra's run folder: the folder being resumed, else outputs/<overrides>."""
    if isinstance(resume, str) and resume.lower() not in ("true", "false"):
        return resume
    return f"outputs/{run_name(overrides)}"


OmegaConf.register_new_resolver("run_name", run_name, replace=True)
OmegaConf.register_new_resolver("run_folder", run_folder, replace=True)


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> float:
    # Check every value and build every component before any work (no real step, no file):
    # a bad value exits with status 2 and one message naming the key.
    try:
        hydra_cfg = HydraConfig.get()
        cfg, run_dir, state = utils.resolve_resume(
            cfg, hydra_cfg.runtime.output_dir, list(hydra_cfg.overrides.task)
        )
        utils.validate_config(cfg)
        trainer, generators = build_components(cfg, run_dir)
    except utils.ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)

    # Only now the run folder: its config and the logger (TorchRL CSV / wandb offline / none),
    # continuing the logger's counters on resume.
    run_dir.mkdir(parents=True, exist_ok=True)
    if state is None:
        # The run's own config (Hydra's .hydra/config.yaml is rewritten by every invocation).
        OmegaConf.save(cfg, run_dir / utils.RUN_CONFIG)
    logger = utils.make_logger(cfg.logger, run_dir, state)
    if logger is not None and state is None:
        logger.log_hparams(OmegaConf.to_container(cfg, resolve=True))
    trainer.logger = logger

    # Algorithm 1, resumable: checkpoint after the warm-up and after every iteration.
    if state is not None:
        trainer.load_state_dict(state)
        utils.restore_global_rng(state)
        print(f"resuming {run_dir} after iteration {trainer.iteration}", file=sys.stderr)
    trainer.train()

    results = outputs.write_outputs(trainer, cfg, run_dir)
    print(outputs.format_summary(results))
    print(f"run folder: {run_dir}")
    if logger is not None:
        logger.close()
    return results["iterations"][-1]["return_mean"]


def build_components(cfg: DictConfig, run_dir: Path) -> tuple:
    """Seed, then env, warm-up agent, world model, planner, baselines, trainer (no real step)."""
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
    )

    # Risk-aware planner (CVaR of the imagined returns, CMA-ES over action sequences).
    planner = utils.build(
        "planner", utils.make_planner, cfg.planner, model_env, agent, generators["planner"]
    )

    # Baselines RAMCO must beat: random and zero actions, the same planner on the true dynamics
    # (oracle) and greedy on it (horizon 1). Run before the warm-up, not added to D.
    baselines = utils.make_baselines(cfg, env, agent, generators)

    # The logger comes later, once the run folder exists.
    trainer = utils.build(
        "trainer",
        utils.make_trainer,
        cfg,
        env,
        world_model,
        planner,
        agent,
        baselines,
        generators,
        None,
        run_dir,
    )
    return trainer, generators


if __name__ == "__main__":
    main()
