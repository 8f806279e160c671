"""One orchestration for every training recipe: resume, run folder, config, logger, train, outputs.

``recipes/ramco.py``, ``recipes/baselines.py`` and ``recipes/model_study.py`` differ only in
how their run is built, which folder policy and outputs they have and a few words of their
log; each describes itself by a :class:`Recipe` and calls :func:`run_command`, which does, in
order:

1. resolve the run folder and the checkpoint to continue (``Recipe.resolve``, by default
   :func:`resume.resolve_resume`; a finished run the policy skips ends here), check the config
   (``Recipe.check``, by default :func:`utils.check_config`) and build the run: every value
   checked, nothing written. A bad value exits with status 2 and one message naming the key,
   and the folder Hydra created is removed again (:func:`folders.remove_stub`);
2. only then the run folder: the run's own config (``Recipe.run_config``, for
   ``resume=<folder>``), the logger where the recipe has one (continuing its counters on
   resume) and the loop (``Recipe.make``, by default :func:`components.make_trainer`: cheap,
   no real step);
3. on resume, the checkpoint into the loop and the process-global RNG states;
4. the loop, resumable (a checkpoint that cannot be written exits with status 1);
5. the outputs (``Recipe.finish``; by default ``results.json``, ``episodes.csv`` and the plots
   of :func:`outputs.write_outputs` and the summary table in the log).
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tqdm.contrib.logging import logging_redirect_tqdm

from torchrl_ramco_recipes import components, folders, outputs, resume, utils

__all__ = ["SKIP", "Recipe", "run_command"]


#: What ``Recipe.resolve`` returns for a finished run its folder policy skips.
SKIP = "skip"


@dataclass(frozen=True)
class Recipe:
    """What a recipe adds to :func:`run_command`.

    Attributes:
        log: the recipe's logger (Hydra's job log: ``<run folder>/<recipe>.log``).
        run_config: the file name of the run's own config in its folder.
        build: ``cfg -> run`` (a ``RunPlan`` for the default ``make``), every value checked,
            nothing written (``ConfigError``).
        started: ``(cfg, run_dir) -> str``, the log line of a new run.
        resumed: ``trainer -> str``, where a resumed run continues (after ``resuming <dir>``).
        summary_rows: whether the summary table reads the episode rows (loops whose
            ``results.json`` has no per-iteration rows: MBPO, the model-free baselines).
        resolve: ``(cfg, output_dir, overrides, run_config) -> (cfg, run_dir, state)``, the
            folder policy; ``state`` is the checkpoint to continue, ``None`` or :data:`SKIP`.
        check: ``cfg -> None``, the checks no constructor makes (``ConfigError``).
        make: ``(run, logger, run_dir) -> trainer``, cheap; the trainer has ``train()``,
            ``load_state_dict(state)`` and ``generators``.
        finish: ``(trainer, cfg, run_dir) -> results``, the outputs and their log lines.
        has_logger: whether the run logs scalars (``cfg.logger``).
    """

    log: logging.Logger
    run_config: str
    build: Callable[[DictConfig], Any]
    started: Callable[[DictConfig, Path], str]
    resumed: Callable[[Any], str]
    summary_rows: bool = False
    resolve: Callable[..., tuple[DictConfig, Path, Any]] = resume.resolve_resume
    check: Callable[[DictConfig], None] = utils.check_config
    make: Callable[[Any, Any, Path], Any] = components.make_trainer
    finish: Callable[[Any, DictConfig, Path], dict[str, Any]] | None = None
    has_logger: bool = True


def run_command(cfg: DictConfig, recipe: Recipe) -> dict[str, Any] | None:
    """Run (or continue) the command line's run; returns its ``results.json``.

    See the module docstring for the order of the stages. ``None`` for a run the folder policy
    skips (finished).
    """
    logging.captureWarnings(True)  # warnings go to the recipe's log and the console too
    hydra_cfg = HydraConfig.get()
    output_dir = Path(hydra_cfg.runtime.output_dir)
    try:
        cfg, run_dir, state = recipe.resolve(
            cfg, output_dir, list(hydra_cfg.overrides.task), run_config=recipe.run_config
        )
        if state is SKIP:
            recipe.log.info("resume=true: %s is finished; nothing to do", run_dir)
            return None
        recipe.check(cfg)
        plan = recipe.build(cfg)
    except utils.ConfigError as err:
        folders.remove_stub(output_dir)
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)

    run_dir.mkdir(parents=True, exist_ok=True)
    if state is None:
        # The run's own config (Hydra's .hydra/config.yaml is rewritten by every invocation).
        OmegaConf.save(cfg, run_dir / recipe.run_config)
    logger = utils.make_logger(cfg.logger, run_dir, state) if recipe.has_logger else None
    if logger is not None and state is None:
        logger.log_hparams(OmegaConf.to_container(cfg, resolve=True))
    trainer = recipe.make(plan, logger, run_dir)

    log = recipe.log
    if state is not None:
        components.complete_generator_states(state, trainer.generators)
        trainer.load_state_dict(state)
        components.restore_global_rng(state)
        log.info("resuming %s %s", run_dir, recipe.resumed(trainer))
    else:
        log.info("%s", recipe.started(cfg, run_dir))
    with logging_redirect_tqdm():  # log lines above the progress bars, not through them
        resume.train_or_exit(trainer, log)

    if recipe.finish is not None:
        results = recipe.finish(trainer, cfg, run_dir)
    else:
        results = outputs.write_outputs(trainer, cfg, run_dir)
        rows = trainer.episodes if recipe.summary_rows else None
        summary = outputs.format_summary(results, rows)
        log.info("%s\nrun folder: %s\nlearning curve: %s", summary, run_dir,
                 run_dir / outputs.CURVE)  # fmt: skip
    if logger is not None:
        logger.close()
    return results
