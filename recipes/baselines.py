"""The paper's baselines, one per run, on RAMCO's envs, logger, seeds and run folders.

    python recipes/baselines.py algo=pets env=antx         # PETS (Chua et al. 2018)
    python recipes/baselines.py algo=mbmf                   # MBMF's model-based part
    python recipes/baselines.py algo=mbpo env=antx         # MBPO (Janner et al. 2019)
    python recipes/baselines.py algo=sac env=antx total_frames=80000 seed=0  # model-free
    python recipes/baselines.py algo=ppo algo.lr=1e-3 model_free.eval_every=5000
    python recipes/baselines.py -m algo=sac,ppo,ddpg seed=0,1,2  # hydra/launcher=slurm: a cluster
    python recipes/baselines.py algo=pets planner/risk_measure=gaussian_cvar  # RAMCO's CVaR
    python recipes/baselines.py algo=pets experiment=quick  # CPU-sized (algo_experiment/)
    python recipes/baselines.py -m algo=pets,mbmf,mbpo seed=0,1,2
    python recipes/baselines.py algo=pets resume=true       # continue this command's run

``conf/baselines.yaml`` is ``conf/config.yaml``'s shared part (``common.yaml``: env, warm-up,
world model, planner, logger, trainer, run flags, Hydra's folders) plus the ``algo`` group,
which selects and overrides those groups with each algorithm's paper defaults, and
``total_frames``, the real-step budget. PETS and MBMF are ``RAMCOTrainer`` runs: the
components are built by the same ``components.build_components`` as RAMCO's. MBPO is its own loop,
``MBPOTrainer``, on the same env, warm-up agent (its SAC) and world model (its ensemble), built
by the same ``components.build_base``, with its settings in the ``mbpo`` section. SAC, PPO and
DDPG are ``ModelFreeTrainer`` runs of the package's agent of that name (the class RAMCO's
warm-up uses), its arguments the ``algo`` section, the loop's the ``model_free`` section. Reads as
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

from torchrl_ramco._checks import check_int
from torchrl_ramco._registry import Registry
from torchrl_ramco.envs.rewards import known_env_fn
from torchrl_ramco.trainers.checkpoint import CHECKPOINT_NAME
from torchrl_ramco.trainers.mbpo import MBPOTrainer
from torchrl_ramco.trainers.model_free import ModelFreeTrainer
from torchrl_ramco_recipes import components, controllers, folders, outputs, resume, utils
from torchrl_ramco_recipes.utils import _container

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


#: Config keys of the arguments every streamed loop (MBPO, model-free) takes from the recipe.
STREAMED_KEYS = {
    "total_frames": "total_frames",
    "algorithm": "algorithm",
    "env_name": "env.name",
    "seed": "seed",
    "env": "env.batch_size",
    "baselines": "baselines",
    "baseline_episodes": "trainer.baseline_episodes",
    "max_episode_steps": "trainer.max_episode_steps",
}


def trivial_baselines(
    cfg: DictConfig, env: Any, agent: Any, generators: dict[str, Any]
) -> dict[str, Any]:
    """The run's baseline controllers of no skill (random, zero) for a loop without a planner.

    ``greedy_h1``, ``oracle`` and ``untrained`` are a planner (on the true dynamics, on the
    untrained model), which MBPO and the model-free baselines have none of (their ``planner``
    group is not used): they are left out of ``baselines`` (``null``: the env's defaults).
    """
    trivial = cfg.copy()
    names = cfg.get("baselines")
    names = (
        utils.DEFAULT_BASELINES.get(cfg.env.name, ("random", "zero")) if names is None else names
    )
    trivial.baselines = [n for n in names if n not in ("greedy_h1", "oracle", "untrained")]
    return controllers.make_baselines(trivial, env, agent, generators)


def check_total_frames(cfg: DictConfig) -> None:
    """``total_frames`` (the real-step budget) is an int >= 1, or a ConfigError naming it."""
    utils.build(
        "total_frames",
        check_int,
        "total_frames",
        cfg.get("total_frames"),
        minimum=1,
        keys={"total_frames": "total_frames"},
    )


def build_mbpo(cfg: DictConfig) -> dict[str, Any]:
    """``MBPOTrainer``'s arguments (Janner et al. 2019), every value checked, nothing written.

    The env, the SAC agent (the ``warmup`` section: ``SACWarmup``) and the ensemble (the
    ``world_model`` section) come from :func:`components.build_base`, as every run's; the loop's
    settings are the ``mbpo`` section (its keys are ``MBPOTrainer`` argument names), the model
    fit ``world_model.fit``, the budget ``total_frames``. The reward of model rollouts is the
    env's known ``reward_fn``, or the model's reward head when the env has none
    (``world_model.reward_head: null`` picks); ``termination_fn`` the env's, if any.

    The trainer is built once here with everything but its logger and checkpoint (cheap: no real
    step, no buffer allocated), so that its checks, ``MBPOTrainer.check_arguments`` and those of
    the components (an unbatched env, a ``GaussianEnsembleWorldModel``, a SAC agent), refuse a
    bad value before the run folder exists; a ``ValueError`` names the config key
    (``mbpo.real_ratio must be a float in [0, 1], got 2``).
    """
    check_total_frames(cfg)  # first: D_env's capacity interpolates it
    generators, env, agent, model = components.build_base(cfg)
    settings = OmegaConf.to_container(cfg.mbpo, resolve=True)
    settings.update(
        total_frames=cfg.total_frames,
        fit_kwargs=OmegaConf.to_container(cfg.world_model.fit, resolve=True),
        algorithm=cfg.get("algorithm", "mbpo"),
        env_name=utils.env_label(cfg.env),
        seed=cfg.seed,
    )
    arguments = dict(
        env=env,
        model=model,
        agent=agent,
        reward_fn=None if model.reward_head else env.reward_fn,
        termination_fn=known_env_fn(env, "termination_fn"),  # None: Eidos, AntX never end
        forward_displacement=utils.forward_displacement_fn(cfg.env.name),
        hazard_steps=utils.hazard_steps_fn(env),
        generator=generators["fit"],
        generators={name: generators[name] for name in ("fit", "warmup", "random")},
        progress=bool(cfg.progress),
        baselines=trivial_baselines(cfg, env, agent, generators),
        baseline_episodes=cfg.trainer.baseline_episodes,
        max_episode_steps=cfg.trainer.get("max_episode_steps"),
        **settings,
    )
    keys = {k: f"mbpo.{k}" for k in cfg.mbpo}
    keys.update({k: f"world_model.fit.{k}" for k in cfg.world_model.fit})
    keys.update(STREAMED_KEYS, fit_kwargs="world_model.fit", agent="warmup")
    keys.update(model="world_model.name")
    utils.build("mbpo", MBPOTrainer, keys=keys, **arguments)
    return arguments


def make_mbpo_trainer(
    arguments: dict[str, Any], logger: Logger | None, run_dir: Path
) -> MBPOTrainer:
    """``MBPOTrainer`` of checked :func:`build_mbpo` arguments, logging to ``logger``.

    Cheap (no real step, no file); every checkpoint in ``run_dir`` also holds the global RNG
    states (``components.capture_global_rng``), as RAMCO's.
    """
    return MBPOTrainer(
        **arguments,
        logger=logger,
        extra_state=components.capture_global_rng,
        checkpoint_path=Path(run_dir) / CHECKPOINT_NAME,
    )


def build_model_free(cfg: DictConfig) -> dict[str, Any]:
    """``ModelFreeTrainer``'s arguments (SAC, PPO, DDPG), every value checked, nothing written.

    The learner is the package's agent of that name (``WARMUP_AGENTS[cfg.algorithm]``: the
    same class as RAMCO's warm-up agent) with the ``algo`` section as its arguments (TorchRL's
    SOTA values, ``conf/algo/<algo>.yaml``), built on the env by
    :func:`components.build_env_and_agent` as every run's; the loop's settings are the
    ``model_free`` section, the budget ``total_frames``; the evaluations run on a second env
    of the same section (same world: Eidos' ``world_seed``). A bad value raises a
    ``ConfigError`` naming its key (``algo.lr must be a float > 0, got -1.0``).
    """
    check_total_frames(cfg)  # first: the replay buffer's capacity interpolates it
    section = OmegaConf.create({"name": cfg.algorithm, **_container(cfg.algo)})
    generators, env, agent = components.build_env_and_agent(cfg, section, agent_key="algo")
    settings = _container(cfg.model_free)
    eval_env = None
    if settings.get("eval_every") is not None:
        eval_env = utils.build("env", utils.make_env, cfg.env, cfg.device)
    arguments = dict(
        env=env,
        agent=agent,
        total_frames=cfg.total_frames,
        eval_env=eval_env,
        forward_displacement=utils.forward_displacement_fn(cfg.env.name),
        hazard_steps=utils.hazard_steps_fn(env),
        generators={name: generators[name] for name in ("warmup", "random")},
        progress=bool(cfg.progress),
        algorithm=cfg.algorithm,
        env_name=utils.env_label(cfg.env),
        seed=cfg.seed,
        baselines=trivial_baselines(cfg, env, agent, generators),
        baseline_episodes=cfg.trainer.baseline_episodes,
        max_episode_steps=cfg.trainer.get("max_episode_steps"),
        **settings,
    )
    keys = {k: f"model_free.{k}" for k in cfg.model_free}
    keys.update(STREAMED_KEYS, agent="algo")
    utils.build("model_free", ModelFreeTrainer, keys=keys, **arguments)
    return arguments


def make_model_free_trainer(
    arguments: dict[str, Any], logger: Logger | None, run_dir: Path
) -> ModelFreeTrainer:
    """``ModelFreeTrainer`` of checked :func:`build_model_free` arguments (cheap, no file)."""
    return ModelFreeTrainer(
        **arguments,
        logger=logger,
        extra_state=components.capture_global_rng,
        checkpoint_path=Path(run_dir) / CHECKPOINT_NAME,
    )


#: ``algorithm`` (set by ``conf/algo/<name>.yaml``) -> its loop. PETS and MBMF are RAMCO's loop
#: with other components (``RAMCOTrainer``); MBPO has its own (``MBPOTrainer``).
ALGORITHMS: Registry[Loop] = Registry("algorithm")
ALGORITHMS.register("pets", Loop(components.build_components, components.make_trainer))
ALGORITHMS.register("mbmf", Loop(components.build_components, components.make_trainer))
ALGORITHMS.register("mbpo", Loop(build_mbpo, make_mbpo_trainer))
for _name in ("sac", "ppo", "ddpg"):
    ALGORITHMS.register(_name, Loop(build_model_free, make_model_free_trainer))


@hydra.main(version_base="1.3", config_path="../conf", config_name="baselines")
def main(cfg: DictConfig) -> float:
    logging.captureWarnings(True)  # warnings go to baselines.log and the console too
    hydra_cfg = HydraConfig.get()
    output_dir = Path(hydra_cfg.runtime.output_dir)
    # Check every value and build every component before any work (no real step, no file): a
    # bad value exits with status 2 and one message naming the key; Hydra's folder is removed.
    try:
        cfg, run_dir, state = resume.resolve_resume(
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
        components.complete_generator_states(state, trainer.generators)
        trainer.load_state_dict(state)
        components.restore_global_rng(state)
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
        resume.train_or_exit(trainer, log)

    results = outputs.write_outputs(trainer, cfg, run_dir)
    summary = outputs.format_summary(results, trainer.episodes)
    log.info("%s\nrun folder: %s\nlearning curve: %s", summary, run_dir, run_dir / outputs.CURVE)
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
