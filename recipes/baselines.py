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
warm-up uses), its arguments the ``algo`` section, the loop's the ``model_free`` section. Runs
as recipes/ramco.py does, through ``command.run_command``: config check and every component
built (nothing written), then the run folder and logger, the trainer, the loop, the outputs.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import hydra
from omegaconf import DictConfig, OmegaConf

from torchrl_ramco._checks import check_int
from torchrl_ramco._registry import Registry
from torchrl_ramco.envs.rewards import known_env_fn
from torchrl_ramco.trainers.mbpo import MBPOTrainer
from torchrl_ramco.trainers.model_free import ModelFreeTrainer
from torchrl_ramco.trainers.settings import MBPOSettings, ModelFreeSettings
from torchrl_ramco_recipes import command, components, controllers, utils
from torchrl_ramco_recipes.utils import _container

log = logging.getLogger("baselines")
CONF = Path(__file__).resolve().parents[1] / "conf"
#: The config a run started with, for resume=<run folder> (Hydra's own is rewritten each call).
RUN_CONFIG = "baselines_config.yaml"


#: Config keys of the components a loop's ``check_components`` names.
COMPONENT_KEYS = {"env": "env.batch_size", "agent": "warmup", "model": "world_model.name"}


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


def build_mbpo(cfg: DictConfig) -> components.RunPlan:
    """The ``MBPOTrainer`` run (Janner et al. 2019), every value checked, nothing written.

    The env, the SAC agent (the ``warmup`` section: ``SACWarmup``) and the ensemble (the
    ``world_model`` section) come from :func:`components.build_base`, as every run's; the loop's
    ``MBPOSettings`` are the ``mbpo`` section (its keys are the settings' fields), the model
    fit ``world_model.fit``, the budget ``total_frames``. The reward of model rollouts is the
    env's known ``reward_fn``, or the model's reward head when the env has none
    (``world_model.reward_head: null`` picks); ``termination_fn`` the env's, if any.

    The settings, the context and ``MBPOTrainer.check_components`` (an unbatched env, a
    ``GaussianEnsembleWorldModel``, a SAC agent) refuse a bad value before the run folder
    exists; the ``ConfigError`` names the config key (``mbpo.real_ratio must be a float in
    [0, 1], got 2``).
    """
    check_total_frames(cfg)  # first: D_env's capacity interpolates it
    generators, env, agent, model = components.build_base(cfg)
    values = {**_container(cfg.mbpo), "total_frames": cfg.total_frames,
              "fit": _container(cfg.world_model.fit)}  # fmt: skip
    keys = {"fit": "world_model.fit", "total_frames": "total_frames"}
    settings = utils.make_settings("mbpo", MBPOSettings, values, keys=keys)
    context = components.run_context(
        cfg,
        env,
        trivial_baselines(cfg, env, agent, generators),
        {name: generators[name] for name in ("fit", "warmup", "random")},
        cfg.get("algorithm", "mbpo"),
    )
    reward_fn = None if model.reward_head else env.reward_fn
    utils.check_components(
        "mbpo", MBPOTrainer.check_components, env, model, agent, reward_fn, keys=COMPONENT_KEYS
    )
    loop_components = dict(
        env=env,
        model=model,
        agent=agent,
        reward_fn=reward_fn,
        termination_fn=known_env_fn(env, "termination_fn"),  # None: Eidos, AntX never end
        generator=generators["fit"],
    )
    return components.RunPlan(MBPOTrainer, loop_components, settings, context)


def build_model_free(cfg: DictConfig) -> components.RunPlan:
    """The ``ModelFreeTrainer`` run (SAC, PPO, DDPG), every value checked, nothing written.

    The learner is the package's agent of that name (``WARMUP_AGENTS[cfg.algorithm]``: the
    same class as RAMCO's warm-up agent) with the ``algo`` section as its arguments (TorchRL's
    SOTA values, ``conf/algo/<algo>.yaml``), built on the env by
    :func:`components.build_env_and_agent` as every run's; the loop's ``ModelFreeSettings``
    are the ``model_free`` section, the budget ``total_frames``; the evaluations run on a
    second env of the same section (same world: Eidos' ``world_seed``). A bad value raises a
    ``ConfigError`` naming its key (``algo.lr must be a float > 0, got -1.0``).
    """
    check_total_frames(cfg)  # first: the replay buffer's capacity interpolates it
    section = OmegaConf.create({"name": cfg.algorithm, **_container(cfg.algo)})
    generators, env, agent = components.build_env_and_agent(cfg, section, agent_key="algo")
    values = {**_container(cfg.model_free), "total_frames": cfg.total_frames}
    settings = utils.make_settings(
        "model_free", ModelFreeSettings, values, keys={"total_frames": "total_frames"}
    )
    eval_env = None
    if settings.eval_every is not None:
        eval_env = utils.build("env", utils.make_env, cfg.env, cfg.device)
    context = components.run_context(
        cfg,
        env,
        trivial_baselines(cfg, env, agent, generators),
        {name: generators[name] for name in ("warmup", "random")},
        cfg.algorithm,
    )
    utils.check_components(
        "model_free",
        ModelFreeTrainer.check_components,
        env,
        agent,
        settings,
        eval_env,
        keys={**COMPONENT_KEYS, "agent": "algo"},
    )
    loop_components = dict(env=env, agent=agent, eval_env=eval_env)
    return components.RunPlan(ModelFreeTrainer, loop_components, settings, context)


#: ``algorithm`` (set by ``conf/algo/<name>.yaml``) -> its loop. PETS and MBMF are RAMCO's loop
#: with other components (``RAMCOTrainer``); MBPO has its own (``MBPOTrainer``).
ALGORITHMS: Registry[Callable[[DictConfig], components.RunPlan]] = Registry("algorithm")
ALGORITHMS.register("pets", components.build_components)
ALGORITHMS.register("mbmf", components.build_components)
ALGORITHMS.register("mbpo", build_mbpo)
for _name in ("sac", "ppo", "ddpg"):
    ALGORITHMS.register(_name, build_model_free)


def build(cfg: DictConfig) -> components.RunPlan:
    """The run of ``cfg.algorithm`` (:data:`ALGORITHMS`), every value checked, nothing written."""
    return utils.build("algorithm", ALGORITHMS.get, cfg.get("algorithm"))(cfg)


#: The baselines' run for ``command.run_command`` (resumable as RAMCO's).
RECIPE = command.Recipe(
    log=log,
    run_config=RUN_CONFIG,
    build=build,
    started=lambda cfg, run_dir: (
        f"{cfg.algorithm} on {cfg.env.name}, {cfg.total_frames} real steps: run folder {run_dir}"
    ),
    resumed=lambda trainer: f"after {trainer.real_steps} real steps",
    summary_rows=True,
)


@hydra.main(version_base="1.3", config_path="../conf", config_name="baselines")
def main(cfg: DictConfig) -> float:
    """The run of the command line; returns its final return (for sweeps)."""
    return command.run_command(cfg, RECIPE)["final_return"]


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
