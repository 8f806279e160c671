"""The paper's model-based baselines, one per run, on RAMCO's envs, logger, seeds and run folders.

    python recipes/baselines.py algo=pets env=antx         # PETS (Chua et al. 2018)
    python recipes/baselines.py algo=mbmf                   # MBMF's model-based part
    python recipes/baselines.py algo=pets planner/risk_measure=gaussian_cvar  # RAMCO's CVaR
    python recipes/baselines.py algo=pets experiment=quick  # CPU-sized (algo_experiment/)
    python recipes/baselines.py -m algo=pets,mbmf seed=0,1,2
    python recipes/baselines.py algo=pets resume=true       # continue this command's run

``conf/baselines.yaml`` is ``conf/config.yaml``'s shared part (``common.yaml``: env, warm-up,
world model, planner, logger, trainer, run flags, Hydra's folders) plus the ``algo`` group,
which selects and overrides those groups with each algorithm's paper defaults, and
``total_frames``, the real-step budget. PETS and MBMF are ``RAMCOTrainer`` runs: the
components are built by the same ``utils.build_components`` as RAMCO's. Reads as
recipes/ramco.py: config check and every component built (nothing written), then the run folder
and logger, the trainer, the loop, the outputs.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from torchrl.record.loggers import Logger
from tqdm.contrib.logging import logging_redirect_tqdm

from torchrl_ramco._registry import Registry
from torchrl_ramco_recipes import folders, outputs, utils

log = logging.getLogger("baselines")
CONF = Path(__file__).resolve().parents[1] / "conf"
#: The config a run started with, for resume=<run folder> (Hydra's own is rewritten each call).
RUN_CONFIG = "baselines_config.yaml"


@dataclass(frozen=True)
class Loop:
    """How an algorithm's run is built: its components (checked, nothing written), its trainer.

    Attributes:
        build: ``cfg -> arguments`` of the trainer, every value checked.
        make_trainer: ``(arguments, logger, run_dir) -> trainer`` (cheap: no real step).
    """

    build: Callable[[DictConfig], dict[str, Any]]
    make_trainer: Callable[[dict[str, Any], Logger | None, Path], Any]


#: ``algorithm`` (set by ``conf/algo/<name>.yaml``) -> its loop. PETS and MBMF are RAMCO's loop
#: with other components (``RAMCOTrainer``).
ALGORITHMS: Registry[Loop] = Registry("algorithm")
ALGORITHMS.register("pets", Loop(utils.build_components, utils.make_trainer))
ALGORITHMS.register("mbmf", Loop(utils.build_components, utils.make_trainer))


@hydra.main(version_base="1.3", config_path="../conf", config_name="baselines")
def main(cfg: DictConfig) -> float:
    logging.captureWarnings(True)  # warnings go to baselines.log and the console too
    hydra_cfg = HydraConfig.get()
    output_dir = Path(hydra_cfg.runtime.output_dir)
    # Check every value and build every component before any work (no real step, no file): a
    # bad value exits with status 2 and one message naming the key; Hydra's folder is removed.
    try:
        cfg, run_dir, state = utils.resolve_resume(
            cfg, output_dir, list(hydra_cfg.overrides.task), run_config=RUN_CONFIG
        )
        utils.check_config(cfg)
        loop = utils.build("algorithm", ALGORITHMS.get, cfg.get("algorithm"))
        arguments = loop.build(cfg)
    except utils.ConfigError as err:
        folders.remove_stub(output_dir)
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)

    run_dir.mkdir(parents=True, exist_ok=True)
    if state is None:
        OmegaConf.save(cfg, run_dir / RUN_CONFIG)
    logger = utils.make_logger(cfg.logger, run_dir, state)
    if logger is not None and state is None:
        logger.log_hparams(OmegaConf.to_container(cfg, resolve=True))
    trainer = loop.make_trainer(arguments, logger, run_dir)

    if state is not None:
        trainer.load_state_dict(state)
        utils.restore_global_rng(state)
        log.info("resuming %s after %d real steps", run_dir, trainer.real_steps)
    else:
        log.info(
            "%s on %s, %d real steps: run folder %s",
            cfg.algorithm,
            cfg.env.name,
            cfg.total_frames,
            run_dir,
        )
    with logging_redirect_tqdm():
        trainer.train()

    results = outputs.write_outputs(trainer, cfg, run_dir)
    log.info("%s\nrun folder: %s", outputs.format_summary(results), run_dir)
    if logger is not None:
        logger.close()
    return results["final_return"]


def check_choices(args: list[str], conf: Path = CONF) -> None:
    """Exit with status 2 on an unknown option of a group of ``conf/`` (``algo=nope``, ``env=ant``).

    Hydra itself stops such a command line with status 1 after composing; checked here, before
    Hydra starts, it fails like every other bad value: status 2, the key and the valid names.
    Multirun lists (``algo=pets,nope``) are checked item by item; anything Hydra's parser
    rejects is left to Hydra.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parser = OverridesParser.create()
    for arg in args:
        if arg.startswith("-") or "=" not in arg:
            continue
        try:
            (override,) = parser.parse_overrides([arg])
        except Exception:  # Hydra reports its own syntax errors
            continue
        group = override.key_or_group
        folder = conf / group
        # Hydra's own groups (hydra/launcher=...) also take its plugins' options: not checked.
        if group.startswith("hydra") or override.is_delete() or override.package:
            continue
        if not folder.is_dir():
            continue
        values = (
            list(override.sweep_string_iterator())
            if override.is_sweep_override()
            else [override.get_value_element_as_str()]
        )
        names = sorted(p.stem for p in folder.glob("*.yaml"))
        bad = [v for v in values if v not in names and v != "null"]
        if bad:
            choices = ", ".join(repr(n) for n in names)
            print(
                f"error: invalid configuration: {group}: unknown option {bad[0]!r}: valid "
                f"choices are {choices}",
                file=sys.stderr,
            )
            sys.exit(2)


if __name__ == "__main__":
    check_choices(sys.argv[1:])
    main()
