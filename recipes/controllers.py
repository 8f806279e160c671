"""The baseline controllers of a run: what its planner's returns are read against.

:func:`make_baselines` builds the controllers that ``cfg.baselines`` names (``null``: the env's
:data:`~torchrl_ramco_recipes.utils.DEFAULT_BASELINES`): uniform random and zero actions, the
run's planner on the env's true dynamics (``greedy_h1`` at horizon 1, ``oracle`` as
configured) and the same planner on the untrained world model. They run before the warm-up and
add nothing to the data set D (``docs/envs.md``, "Hazard" and "Oracle model envs").
"""

from __future__ import annotations

import copy
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import EnvBase

from torchrl_ramco.envs.registry import ORACLE_ENVS
from torchrl_ramco_recipes.utils import (
    DEFAULT_BASELINES,
    ConfigError,
    build,
    make_model_env,
    make_planner,
)

__all__ = ["make_baselines", "make_oracle_env"]


def make_oracle_env(
    env_name: str, env: EnvBase, generator: torch.Generator | None = None
) -> EnvBase:
    """The env's oracle model env ``ORACLE_ENVS[env_name]`` (its true dynamics), for baselines.

    An Eidos with process noise (``state_snr_db``) gets an oracle that draws that noise on
    every imagined step, from ``generator`` (:class:`~torchrl_ramco.envs.oracle.EidosOracleEnv`,
    ``process_noise``): the planner on the true dynamics then sees the risk a plan runs.
    """
    if stochastic_oracle(env_name, env):
        return ORACLE_ENVS.build(env_name, env, process_noise=True, generator=generator)
    return ORACLE_ENVS.build(env_name, env)


def stochastic_oracle(env_name: str, env: EnvBase) -> bool:
    """Whether the env's oracle draws process noise (an Eidos with ``state_snr_db``)."""
    return env_name == "eidos" and getattr(env, "state_snr_db", None) is not None


def make_baselines(
    cfg: DictConfig,
    env: EnvBase,
    agent: Any,
    generators: dict[str, torch.Generator],
    world_model: torch.nn.Module | None = None,
) -> dict[str, Any]:
    """The baseline controllers named by ``cfg.baselines`` (``null``: the env's defaults).

    ``greedy_h1`` and ``oracle`` are built by :func:`make_planner` from the ``planner`` section
    (so they follow every planner change), on the env's oracle model env, each with its own
    generator; ``greedy_h1`` with ``planning_horizon=1``. Both plan with one particle: the
    oracle's dynamics are deterministic, so ``M`` particles would be ``M`` identical copies (the
    same scores for ``M`` times the cost), except on an Eidos with process noise, whose
    oracle draws it (:func:`make_oracle_env`): there they plan with the planner's ``M``.
    ``untrained`` is the same planner, with all its
    particles, on a model env of a deep copy of ``world_model`` as built (initial weights,
    normaliser unfitted: no data): it needs ``world_model`` and is left out of the env's
    defaults without one. The copy draws no random number, so adding it changes no other draw.
    """
    from torchrl_ramco.trainers.baselines import UniformPolicy, ZeroPolicy

    env_name = cfg.env.name
    default = cfg.get("baselines") is None
    names = list(DEFAULT_BASELINES.get(env_name, ("random", "zero")) if default else cfg.baselines)
    if world_model is None and "untrained" in names:
        if not default:
            raise ConfigError("baselines: 'untrained' needs the run's world model (none here)")
        names.remove("untrained")
    on_oracle = ("greedy_h1", "oracle")
    oracle_env = None
    if any(n in on_oracle for n in names):
        noise = generators["oracle_noise"]
        if not default:
            oracle_env = build("baselines", make_oracle_env, env_name, env, noise)
        else:
            try:  # a partially observed Eidos has no oracle: the defaults then go without
                oracle_env = make_oracle_env(env_name, env, noise)
            except ValueError:
                names = [n for n in names if n not in on_oracle]

    def planner_on_oracle(name: str, overrides: dict[str, Any]) -> Any:
        particles = {} if stochastic_oracle(env_name, env) else {"num_particles": 1}
        planner_cfg = OmegaConf.merge(cfg.planner, {**particles, **overrides})
        return build(
            f"baselines.{name}", make_planner, planner_cfg, oracle_env, agent, generators[name]
        )

    def planner_on_untrained() -> Any:
        model = copy.deepcopy(world_model)
        model_env = build(
            "baselines.untrained",
            make_model_env,
            cfg.world_model,
            env,
            model,
            generators["untrained_model_env"],
        )
        return build(
            "baselines.untrained",
            make_planner,
            cfg.planner,
            model_env,
            agent,
            generators["untrained"],
        )

    factories = {
        "random": lambda: UniformPolicy(env.action_spec, generators["random"]),
        "zero": lambda: build("baselines.zero", ZeroPolicy, env.action_spec),
        "greedy_h1": lambda: planner_on_oracle("greedy_h1", {"planning_horizon": 1}),
        "oracle": lambda: planner_on_oracle("oracle", {}),
        "untrained": planner_on_untrained,
    }
    return {name: factories[name]() for name in names}
