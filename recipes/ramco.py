"""RAMCO (Yu & Rosendo 2021), Algorithm 1, end to end.

    python recipes/ramco.py                              # small real run on Eidos-10 (CPU, minutes)
    python recipes/ramco.py env=antx warmup=sac          # AntX with a SAC warm-up
    python recipes/ramco.py experiment=paper_antx        # the paper's setting
    python recipes/ramco.py -m planner.alpha=0.05,0.25,1.0 planner.planning_horizon=5,10
    python recipes/ramco.py resume=true                  # continue the latest run of this command

Reads top to bottom: config check, seed, env, warm-up agent, world model, planner, baselines,
trainer arguments (all built and checked, nothing written: ``components.build_components``,
which recipes/baselines.py shares), then the run folder and logger, the trainer, the loop. Every
stage's factory is in recipes/utils.py (installed as ``torchrl_ramco_recipes.utils``), their
assembly into a run in recipes/components.py, its config section in conf/, the run-folder
policy in recipes/folders.py.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tqdm.contrib.logging import logging_redirect_tqdm

from torchrl_ramco_recipes import components, folders, outputs, resume, utils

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
        cfg, run_dir, state = resume.resolve_resume(cfg, output_dir, list(hydra_cfg.overrides.task))
        utils.check_config(cfg)
        arguments = components.build_components(cfg)  # shared with recipes/baselines.py
    except utils.ConfigError as err:
        folders.remove_stub(output_dir)
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)

    # Only now the run folder: its config and the logger (TorchRL CSV / wandb offline / none),
    # continuing the logger's counters on resume; then the trainer (cheap: no real step).
    run_dir.mkdir(parents=True, exist_ok=True)
    if state is None:
        # The run's own config (Hydra's .hydra/config.yaml is rewritten by every invocation).
        OmegaConf.save(cfg, run_dir / resume.RUN_CONFIG)
    logger = utils.make_logger(cfg.logger, run_dir, state)
    if logger is not None and state is None:
        logger.log_hparams(OmegaConf.to_container(cfg, resolve=True))
    trainer = components.make_trainer(arguments, logger, run_dir)

    # Algorithm 1, resumable: checkpoint after the warm-up and after every iteration.
    if state is not None:
        components.complete_generator_states(state, trainer.generators)
        trainer.load_state_dict(state)
        components.restore_global_rng(state)
        log.info("resuming %s after iteration %d", run_dir, trainer.iteration)
    else:
        log.info("run folder: %s", run_dir)
    with logging_redirect_tqdm():  # log lines above the progress bars, not through them
        resume.train_or_exit(trainer, log)

    results = outputs.write_outputs(trainer, cfg, run_dir)
    log.info(
        "%s\nrun folder: %s\nlearning curve: %s",
        outputs.format_summary(results),
        run_dir,
        run_dir / outputs.CURVE,
    )
    if logger is not None:
        logger.close()
    return results["details"]["iterations"][-1]["return_mean"]


if __name__ == "__main__":
    main()
