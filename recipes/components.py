"""How a run is assembled from the factories of :mod:`utils`: the ``RAMCOTrainer`` run, the base.

:func:`build_env_and_agent` seeds the process once and builds what every run shares (the env and
a learning agent: RAMCO's warm-up agent, MBPO's SAC, a model-free baseline's learner);
:func:`build_base` adds the world model; :func:`build_components` adds the model env, planner
and baselines and returns the checked arguments of a ``RAMCOTrainer`` run (RAMCO, PETS, MBMF;
:func:`trainer_arguments`); :func:`make_trainer` builds it, checkpointing the process-global RNG
states (:func:`capture_global_rng`, :func:`restore_global_rng`) with it. Nothing here takes a
real step or writes a file. ``recipes/ramco.py`` and ``recipes/baselines.py`` (MBPO:
:func:`build_base`, the model-free baselines: :func:`build_env_and_agent`) share it; each
config section's own ``make_*`` factory is in :mod:`utils`.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from omegaconf import DictConfig
from torchrl.envs import EnvBase
from torchrl.record.loggers import Logger

from torchrl_ramco.trainers.checkpoint import CHECKPOINT_NAME
from torchrl_ramco.trainers.ramco import RAMCOTrainer
from torchrl_ramco_recipes.controllers import make_baselines
from torchrl_ramco_recipes.utils import (
    _container,
    build,
    env_label,
    forward_displacement_fn,
    hazard_steps_fn,
    make_env,
    make_generators,
    make_model_env,
    make_planner,
    make_warmup_agent,
    make_world_model,
)


def trainer_arguments(
    cfg: DictConfig,
    env: EnvBase,
    world_model: torch.nn.Module,
    planner: Any,
    agent: Any,
    baselines: dict[str, Any],
    generators: dict[str, torch.Generator],
) -> dict[str, Any]:
    """``RAMCOTrainer``'s arguments: the ``trainer`` section, the model's fit/validation sections
    and the components, checked by ``RAMCOTrainer.check_arguments`` (nothing is built).

    ``trainer.max_episode_steps: null`` is the env's own episode length (``env.max_steps``);
    ``trainer.warmup_frames: null`` one episode of every env of the batch (PETS' single random
    trial). The top-level ``total_frames`` (the real-step budget; absent: none) and
    ``algorithm`` (absent: ``ramco``) go to the trainer too.
    """
    settings = _container(cfg.trainer)
    if settings.get("max_episode_steps") is None:
        settings["max_episode_steps"] = env.max_steps
    if settings.get("warmup_frames") is None:
        settings["warmup_frames"] = settings["max_episode_steps"] * max(1, env.batch_size.numel())
    settings.setdefault("total_frames", cfg.get("total_frames"))
    settings.setdefault("algorithm", cfg.get("algorithm", "ramco"))
    settings["fit_kwargs"] = _container(cfg.world_model.fit)
    settings["validation_kwargs"] = _container(cfg.world_model.validation)
    keys = {k: f"trainer.{k}" for k in cfg.trainer}
    keys.update({k: f"world_model.fit.{k}" for k in cfg.world_model.fit})
    keys.update({k: f"world_model.validation.{k}" for k in cfg.world_model.validation})
    keys.update(fit_kwargs="world_model.fit", validation_kwargs="world_model.validation")
    keys.update(baselines="baselines", env_name="env.name", seed="seed")
    keys.update(total_frames="total_frames", algorithm="algorithm")
    settings.setdefault("env_name", env_label(cfg.env))  # the labels of the results rows
    settings.setdefault("seed", cfg.seed)
    settings = build(
        "trainer", RAMCOTrainer.check_arguments, agent, baselines=baselines, keys=keys, **settings
    )
    return dict(
        env=env,
        world_model=world_model,
        planner=planner,
        warmup_agent=agent,
        baselines=baselines,
        forward_displacement=forward_displacement_fn(cfg.env.name),
        hazard_steps=hazard_steps_fn(env),
        generator=generators["fit"],
        generators=generators,
        progress=bool(cfg.progress),
        **settings,
    )


class BaseComponents(NamedTuple):
    """What every recipe's run is built on (:func:`build_base`).

    Attributes:
        generators: one generator per sampling component (:func:`make_generators`).
        env: the real env (``env`` section).
        agent: the warm-up agent (``warmup`` section); MBPO's SAC.
        world_model: the world model (``world_model`` section).
    """

    generators: dict[str, torch.Generator]
    env: EnvBase
    agent: Any
    world_model: torch.nn.Module


def build_env_and_agent(
    cfg: DictConfig, agent_cfg: DictConfig | None = None, agent_key: str = "warmup"
) -> tuple[dict[str, torch.Generator], EnvBase, Any]:
    """Seed, then the env and a learning agent, each checked (no real step).

    Args:
        cfg: the run's config.
        agent_cfg: the agent's section (``name`` and the agent's arguments); ``None``:
            ``cfg.warmup`` (RAMCO's warm-up agent, MBPO's SAC).
        agent_key: the config key of that section, for error messages (``algo`` for the
            model-free baselines, whose learner is ``algo``).
    """
    # Seed once, here; every component samples from its own generator (all checkpointed).
    if cfg.num_threads is not None:
        torch.set_num_threads(cfg.num_threads)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    random.seed(cfg.seed)
    generators = make_generators(cfg.seed, cfg.device)

    # Real environment (shapes of everything below come from its specs).
    env = build("env", make_env, cfg.env, cfg.device)

    # The agent: RAMCO's warm-up agent (collects D, then warm-starts the planner, Eq. 12, and
    # keeps learning), MBPO's SAC, or a model-free baseline's learner.
    agent = build(
        agent_key,
        make_warmup_agent,
        cfg.warmup if agent_cfg is None else agent_cfg,
        env,
        cfg.device,
        generators["warmup"],
        cfg.seed,
    )
    return generators, env, agent


def build_base(cfg: DictConfig) -> BaseComponents:
    """Seed, then the env, the warm-up agent and the world model, each checked (no real step).

    The part every model-based run shares: RAMCO, PETS and MBMF (:func:`build_components` adds
    the model env, planner and baselines) and MBPO (``recipes/baselines.py``: its SAC is the
    ``warmup`` agent, its ensemble the ``world_model``).
    """
    generators, env, agent = build_env_and_agent(cfg)

    # World model (WORLD_MODELS[world_model.name]).
    world_model = build("world_model", make_world_model, cfg.world_model, env, cfg.device)
    return BaseComponents(generators, env, agent, world_model)


def build_components(cfg: DictConfig) -> dict[str, Any]:
    """Seed, then env, warm-up agent, world model, planner, baselines: the trainer's arguments.

    The components of every run of ``RAMCOTrainer``: RAMCO (``recipes/ramco.py``), PETS and
    MBMF (``recipes/baselines.py``), which differ only in their config sections. Every
    constructor checks its arguments here; no real step is taken and no file written.
    """
    generators, env, agent, world_model = build_base(cfg)

    # The imagined env built on the world model.
    model_env = build(
        "world_model.model_env",
        make_model_env,
        cfg.world_model,
        env,
        world_model,
        generators["model_env"],
        keys={k: f"world_model.model_env.{k}" for k in cfg.world_model.get("model_env") or {}},
    )

    # MPC planner: the risk measure of the imagined returns, minimised by the optimiser.
    planner = build("planner", make_planner, cfg.planner, model_env, agent, generators["planner"])

    # Baselines RAMCO must beat: random and zero actions, the same planner on the true dynamics
    # (oracle), greedy on it (horizon 1) and on the untrained model (what the learned model must
    # add). Run before the warm-up, not added to D.
    baselines = make_baselines(cfg, env, agent, generators, world_model)

    # The loop's settings (trainer section, model fit / validation), checked like the rest.
    return trainer_arguments(cfg, env, world_model, planner, agent, baselines, generators)


def make_trainer(arguments: dict[str, Any], logger: Logger | None, run_dir: Path) -> RAMCOTrainer:
    """``RAMCOTrainer`` of checked :func:`trainer_arguments`, logging to ``logger``.

    Cheap (no real step, no file); every checkpoint in ``run_dir`` also holds the global RNG
    states (:func:`capture_global_rng`).
    """
    return RAMCOTrainer(
        **arguments,
        logger=logger,
        extra_state=capture_global_rng,
        checkpoint_path=Path(run_dir) / CHECKPOINT_NAME,
    )


# ------------------------------------------------------------------------------ global RNG
def capture_global_rng() -> dict[str, Any]:
    """The process-global torch / NumPy / Python RNG states (the recipe seeds them once).

    The trainer checkpoints only its components' own generators; the recipe passes this as its
    ``extra_state`` so that each checkpoint also holds the global states.
    """
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),
        "python": random.getstate(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def complete_generator_states(checkpoint: dict[str, Any], generators: dict[str, Any]) -> None:
    """Give a checkpoint the states of generators appended to ``GENERATORS`` after it was written.

    Such a generator did not exist in the run that wrote the checkpoint, so that run never drew
    from it: its fresh, seeded state is the state to continue from. Without this, a run
    checkpointed before the name was appended could not be resumed (``restore_rng_state``
    refuses a generator the checkpoint does not hold).
    """
    saved = checkpoint.get("rng", {}).get("generators")
    if saved is None:
        return
    for name, generator in generators.items():
        saved.setdefault(name, generator.get_state())


def restore_global_rng(checkpoint: dict[str, Any]) -> None:
    """Restore the states :func:`capture_global_rng` saved in a checkpoint's ``"extra"``."""
    state = checkpoint.get("extra")
    if state is None:
        return
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
